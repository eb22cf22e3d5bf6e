"""The gamepad's control layout as an SVG picture, drawn from the bindings themselves (docs/teleop.md).

python -m agent.teleop.diagram > docs/teleop/controls.svg
"""

from __future__ import annotations

from agent.teleop.controls import GAMEPAD_KEYS, KEYBOARD_KEYS, Command

# What each command does, in the grasp phase and in a step's phase.
MEANING: dict[Command, str] = {
    Command.LEFT: "g left / previous type",
    Command.RIGHT: "g right / next type",
    Command.UP: "g up / c + step",
    Command.DOWN: "g down / c - step",
    Command.DEEPER: "g deeper (into the door)",
    Command.SHALLOWER: "g shallower",
    Command.PREVIEW: "begin / preview (reduced speed)",
    Command.ACCEPT: "accept / yes",
    Command.REDO: "redo / no",
    Command.OPENED: "mark: opened",
    Command.NOT_OPENED: "mark: not opened",
    Command.ABANDON: "abandon demo / end session",
}
_KEY_NAMES = {
    103: "Up",
    108: "Down",
    105: "Left",
    106: "Right",
    109: "PgDn",
    104: "PgUp",
    57: "Space",
    28: "Enter",
    14: "Backspace",
    24: "O",
    49: "N",
    1: "Esc",
}
_BUTTONS = {
    304: "A",
    305: "B",
    307: "X",
    308: "Y",
    310: "LB",
    311: "RB",
    314: "Back",
    315: "Start",
    316: "Home",
}


def keyboard_key(command: Command) -> str:
    return " / ".join(_KEY_NAMES[code] for code, c in KEYBOARD_KEYS.items() if c is command)


def gamepad_button(command: Command) -> str:
    names = [_BUTTONS[code] for code, c in GAMEPAD_KEYS.items() if c is command and code in _BUTTONS]
    if command in (Command.LEFT, Command.RIGHT, Command.UP, Command.DOWN):
        names = [f"d-pad {command.value}"]
    return " / ".join(names)


def render() -> str:
    """The SVG: a pad outline with each control labelled by what it does, and the keyboard's keys."""
    w, h = 760, 470
    parts = [
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}"'
        ' font-family="DejaVu Sans, sans-serif" font-size="13">',
        f'<rect width="{w}" height="{h}" fill="#ffffff"/>',
        '<text x="20" y="28" font-size="18" font-weight="bold">owmm demos record: gamepad controls</text>',
        # the pad
        '<path d="M190 120 Q250 80 380 90 Q510 80 570 120 Q640 170 650 280 Q655 340 610 345 Q570 348'
        ' 530 290 L230 290 Q190 348 150 345 Q105 340 110 280 Q120 170 190 120 Z"'
        ' fill="#eceff1" stroke="#455a64" stroke-width="2"/>',
        # shoulder buttons
        '<rect x="185" y="92" width="70" height="18" rx="8" fill="#90a4ae"/>',
        '<text x="220" y="106" text-anchor="middle" fill="#fff">LB</text>',
        '<rect x="505" y="92" width="70" height="18" rx="8" fill="#90a4ae"/>',
        '<text x="540" y="106" text-anchor="middle" fill="#fff">RB</text>',
        # d-pad
        '<rect x="205" y="170" width="30" height="90" fill="#607d8b"/>',
        '<rect x="175" y="200" width="90" height="30" fill="#607d8b"/>',
        # face buttons
    ]
    faces = {"Y": (540, 165, "#f9a825"), "X": (510, 195, "#1e88e5"), "B": (570, 195, "#e53935"),
             "A": (540, 225, "#43a047")}  # fmt: skip
    for name, (x, y, colour) in faces.items():
        parts.append(f'<circle cx="{x}" cy="{y}" r="14" fill="{colour}"/>')
        parts.append(
            f'<text x="{x}" y="{y + 5}" text-anchor="middle" fill="#fff" font-weight="bold">{name}</text>'
        )
    for name, x in (("Back", 330), ("Home", 380), ("Start", 430)):
        parts.append(f'<rect x="{x - 20}" y="180" width="40" height="16" rx="7" fill="#78909c"/>')
        parts.append(f'<text x="{x}" y="215" text-anchor="middle" font-size="11">{name}</text>')

    def label(at: tuple[int, int], anchor: str, text: str, to: tuple[int, int]) -> None:
        (x, y), (tx, ty) = at, to
        width = round(7.2 * len(text))  # about 13 px DejaVu Sans: the leader starts where the text ends
        sx, sy = {"start": (x + width + 4, y - 4), "end": (x - width - 4, y - 4), "middle": (x, y - 14)}[
            anchor
        ]
        parts.append(f'<line x1="{sx}" y1="{sy}" x2="{tx}" y2="{ty}" stroke="#90a4ae"/>')
        parts.append(f'<text x="{x}" y="{y}" text-anchor="{anchor}">{text}</text>')

    label((20, 70), "start", f"LB: {MEANING[Command.SHALLOWER]}", (220, 92))
    label((740, 70), "end", f"RB: {MEANING[Command.DEEPER]}", (540, 92))
    label((20, 160), "start", f"up: {MEANING[Command.UP]}", (220, 170))
    label((20, 195), "start", f"left: {MEANING[Command.LEFT]}", (175, 215))
    label((20, 275), "start", f"down: {MEANING[Command.DOWN]}", (220, 260))
    label((20, 235), "start", f"right: {MEANING[Command.RIGHT]}", (265, 215))
    label((740, 140), "end", f"X / Y: {MEANING[Command.ACCEPT]}", (555, 165))
    label((740, 200), "end", f"B: {MEANING[Command.REDO]}", (584, 195))
    label((740, 260), "end", f"A: {MEANING[Command.PREVIEW]}", (540, 239))
    label((300, 320), "middle", f"Back: {MEANING[Command.NOT_OPENED]}", (330, 196))
    label((470, 340), "middle", f"Start: {MEANING[Command.OPENED]}", (430, 196))
    label((385, 360), "middle", f"Home: {MEANING[Command.ABANDON]}", (380, 196))
    keys = ", ".join(f"{keyboard_key(c)} = {c.value.replace('_', ' ')}" for c in MEANING)
    parts.append('<text x="20" y="420" font-weight="bold">Keyboard:</text>')
    half = len(keys) // 2
    cut = keys.index(", ", half) + 2
    parts.append(f'<text x="20" y="440" font-size="12">{keys[:cut]}</text>')
    parts.append(f'<text x="20" y="458" font-size="12">{keys[cut:]}</text>')
    parts.append("</svg>")
    return "\n".join(parts) + "\n"


if __name__ == "__main__":
    print(render(), end="")

"""The console's one page (page.html: HTML, CSS and a little JavaScript that renders the snapshot)."""

from __future__ import annotations

from importlib.resources import files

PAGE = files("agent.console").joinpath("page.html").read_text(encoding="utf-8")

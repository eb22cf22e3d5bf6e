"""Object set files (`set:PATH`, harness/object_sets.py): a list of objects kept in a file."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from agent.errors import ConfigError
from harness.experiments import cli
from harness.object_sets import PARTNET_DIR_ENV, expand_object_names, read_object_set

pytestmark = pytest.mark.unit

REPO = Path(__file__).resolve().parents[2]


def _set(tmp_path: Path, text: str, name: str = "objects.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def test_a_set_expands_in_place_with_its_partnet_folders_under_its_root(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv(PARTNET_DIR_ENV, raising=False)
    path = _set(
        tmp_path,
        'partnet_root = "data"\n'
        'objects = ["A1", "partnet:Fridge/12248:link_1", "partnet:Cabinet/7", "partnet:/abs/1:link_0"]\n',
    )
    root = (tmp_path / "data").resolve()
    assert expand_object_names(["D2", f"set:{path}", "gen:C:1001"]) == (
        "D2",
        "A1",
        f"partnet:{root}/Fridge/12248:link_1",
        f"partnet:{root}/Cabinet/7",
        "partnet:/abs/1:link_0",
        "gen:C:1001",
    )


def test_without_a_root_partnet_folders_are_read_beside_the_set_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv(PARTNET_DIR_ENV, raising=False)
    path = _set(tmp_path, 'objects = ["partnet:Fridge/12248"]\n')
    assert read_object_set(path) == (f"partnet:{tmp_path.resolve()}/Fridge/12248",)


def test_the_environment_names_the_dataset_for_every_set(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv(PARTNET_DIR_ENV, str(tmp_path / "full"))
    path = _set(tmp_path, 'partnet_root = "data"\nobjects = ["partnet:Fridge/12248:link_0"]\n')
    assert read_object_set(path) == (f"partnet:{(tmp_path / 'full').resolve()}/Fridge/12248:link_0",)


@pytest.mark.parametrize(
    ("text", "why"),
    [
        ('objects = ["A1"]\nroot = "x"\n', "unknown key 'root'"),
        ("objects = []\n", "non-empty list of object names"),
        ('objects = ["A1", 3]\n', "non-empty list of object names"),
        ('objects = ["set:other.toml"]\n', "a set cannot name another set"),
        ('objects = ["A1"]\npartnet_root = 3\n', "`partnet_root` must be a path"),
        ("objects = [\n", "not TOML"),
    ],
)
def test_a_wrong_set_file_is_a_config_error_saying_why(tmp_path: Path, text: str, why: str) -> None:
    with pytest.raises(ConfigError, match=why):
        read_object_set(_set(tmp_path, text))


def test_a_missing_set_file_is_a_config_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read it"):
        expand_object_names([f"set:{tmp_path / 'none.toml'}"])


def test_the_committed_partnet_set_names_the_shared_joints(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(PARTNET_DIR_ENV, raising=False)
    names = read_object_set(REPO / "harness/experiments/object_sets/partnet_shared.toml")
    shared = (REPO.parent / "shared/assets/partnet-mobility").resolve()
    assert len(names) == 5
    assert all(n.startswith(f"partnet:{shared}/") for n in names)


def test_reproduce_takes_a_set_where_it_takes_object_names(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    seen = []
    monkeypatch.setattr("harness.experiments.reproduce.reproduce", seen.append)
    path = _set(tmp_path, 'objects = ["A2", "D1"]\n')
    args = argparse.Namespace(
        out=tmp_path / "out", seed=0, workers=1, eval_trials=0, sampled_eval=False, fresh=False, config=None,
        train_objects=["train-A1"], test_objects=[f"set:{path}", "C1"], demos_per_object=1, iterations=1,
        rollouts=1,
    )  # fmt: skip
    assert cli.run_reproduce(args) == 0
    (settings,) = seen
    assert settings.test_objects == ("A2", "D1", "C1")
    assert settings.train_objects == ("train-A1",)

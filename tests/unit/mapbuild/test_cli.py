"""``amber map build`` argument handling (the exploration itself runs end to end in
``tests/integration/test_mapping_explore.py``)."""

from __future__ import annotations

from pathlib import Path

from amber.mapbuild.cli import main

ROOT = Path(__file__).resolve().parents[3]


def test_bad_world_is_a_clear_error(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    assert (
        main(["build", "--world", str(tmp_path / "none.toml"), "--out", str(tmp_path / "m.yaml")])
        == 2
    )
    assert "world file not found" in capsys.readouterr().err

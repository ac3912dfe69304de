"""Result files are never replaced without being told to: the guard itself, ``wetjax demo``
and an experiment refuse before computing anything, and leave the earlier file as it was."""

import importlib.util
import json
import os
import sys

import pytest

from wetjax import cli
from wetjax.io.results import OutputExistsError, ResultFiles

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_guard_refuses_earlier_files_and_rewrites_its_own(tmp_path):
    old = tmp_path / "old.json"
    old.write_text('{"earlier": 1}')
    files = ResultFiles()
    with pytest.raises(OutputExistsError, match="old.json exists"):
        files.check(str(tmp_path / "new.json"), [str(old)])
    with pytest.raises(OutputExistsError):
        files.write_json(str(old), {"later": 2})
    assert json.loads(old.read_text()) == {"earlier": 1}
    new = str(tmp_path / "sub" / "new.json")
    files.write_json(new, {"k": 1})
    files.write_json(new, {"k": 2})  # a part that writes as it goes rewrites its own file
    assert json.load(open(new)) == {"k": 2}
    assert os.listdir(tmp_path / "sub") == ["new.json"]  # no temporary left beside it
    assert ResultFiles(force=True).write_json(str(old), {"later": 2})
    assert json.loads(old.read_text()) == {"later": 2}


def test_guard_lets_a_run_redraw_a_view(tmp_path):
    png = tmp_path / "view.png"
    png.write_bytes(b"old")
    files = ResultFiles()
    files.regenerate(str(png))
    files.check(str(png))  # a figure redrawn from its JSON loses nothing


def test_demo_refuses_to_replace_an_earlier_run(tmp_path, capsys):
    (tmp_path / "demo_pile.json").write_text("earlier")
    assert cli.main(["demo", "--out", str(tmp_path)]) == 2
    assert "demo_pile.json exists" in capsys.readouterr().err
    assert (tmp_path / "demo_pile.json").read_text() == "earlier"
    assert not (tmp_path / "demo_pile.png").exists()


def test_experiment_refuses_before_computing(tmp_path, capsys, monkeypatch):
    monkeypatch.syspath_prepend(os.path.join(ROOT, "experiments"))
    spec = importlib.util.spec_from_file_location(
        "chapter4_guard", os.path.join(ROOT, "experiments", "chapter4.py"))
    chapter4 = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, "chapter4_guard", chapter4)
    spec.loader.exec_module(chapter4)
    (tmp_path / "isochoric_dt.json").write_text("earlier")
    assert chapter4.main(["--tiny", "--parts", "dry,dt", "--out", str(tmp_path)]) == 1
    assert "isochoric_dt.json exists" in capsys.readouterr().err
    assert sorted(os.listdir(tmp_path)) == ["isochoric_dt.json"]  # nothing ran, nothing written


def test_per_seed_runs_of_two_processes_share_one_file(tmp_path, monkeypatch):
    """chapter4's thesis_n_more (experiments/isochoric/thesis_n.py): two processes running
    different seeds (``--more-seeds``) merge their entries under a lock; neither drops the
    other's (finished or running)."""
    monkeypatch.syspath_prepend(os.path.join(ROOT, "experiments"))
    from isochoric import analysis, common, thesis_n

    monkeypatch.setattr(common.RESULTS, "force", True)
    s = {"thesis_n_dwell": 1000.0, "L": 18.0}
    args = type("Args", (), {"setting": "quick", "full": False, "out": str(tmp_path)})()
    other = {"setting": "quick", "dwell": 1000.0, "L": 18.0, "seed_numbers": [3]}
    thesis_n.merge_seed_run(args, s, "thesis_n_more", dict(other))  # process A, still running
    mine = {"setting": "quick", "dwell": 1000.0, "L": 18.0, "seed_numbers": [4]}
    thesis_n.merge_seed_run(args, s, "thesis_n_more", dict(mine))  # process B
    thesis_n.merge_seed_run(args, s, "thesis_n_more", dict(other, wall_s=1.0))  # A finishes
    stale = {"setting": "full", "dwell": 1000.0, "L": 18.0, "seed_numbers": [5]}
    stored = json.load(open(tmp_path / "isochoric_thesis_n_more.json"))
    assert [r["seed_numbers"] for r in stored["runs"]] == [[3], [4]]
    assert stored["runs"][0]["wall_s"] == 1.0 and "wall_s" not in stored["runs"][1]
    assert not thesis_n.same_seed_protocol(stale, args, s)
    # an unfinished run is not pooled into the thresholds
    assert analysis.pooled_thesis_n([dict(mine, F_s={"brackets": [{"low": 1, "high": 2}]})]) == {}

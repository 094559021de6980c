"""Nothing is lost or overwritten: every output path and argument of the commands is checked before the
first episode, outputs are written atomically and never through a symbolic link, an existing file is
replaced only with --overwrite, and every bad argument is one ``error:`` line."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from train import evaluate, ppo, reproduce_paper
from train.config import check_output, write_json

BASE = ["--scenario", "circle_swap", "--env-options", "n_agents=2", "max_cycles=5", "--policy", "nominal",
        "--shield", "none", "--episodes", "1", "--no-progress-bar"]


@pytest.fixture
def no_episode(monkeypatch):
    """Fail the test if an episode starts."""
    def boom(*args, **kwargs):
        raise AssertionError("an episode ran before the error")

    monkeypatch.setattr(evaluate, "run_episode", boom)


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: "), err
    return err[0]


@pytest.mark.usefixtures("no_episode")
def test_unwritable_json_paths_fail_before_any_episode(tmp_path, capsys):
    folder = tmp_path / "existing_dir"
    folder.mkdir()
    assert evaluate.main([*BASE, "--json", str(folder)]) == 2
    assert "is a directory" in _one_error_line(capsys)
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    assert evaluate.main([*BASE, "--json", str(blocker / "x.json")]) == 2
    assert "is not a directory" in _one_error_line(capsys)
    assert evaluate.main([*BASE, "--json", str(tmp_path / "e.json"), "--csv", str(tmp_path / "e.json")]) == 2
    assert "distinct" in _one_error_line(capsys)
    assert not list(tmp_path.rglob("*.tmp")) and sorted(p.name for p in tmp_path.iterdir()) == ["a_file", "existing_dir"]


@pytest.mark.usefixtures("no_episode")
@pytest.mark.parametrize("argv, message", [
    (["--seed", "-1"], "seed: must be an integer >= 0"),
    (["--episodes", "0"], "episodes: must be an integer >= 1"),
    (["--torch-threads", "0"], "torch_threads"),
    (["--animate"], "--plots"),
    (["--shield-options", "alpha=2.0"], "--shield none takes no options"),
    (["--env-options", "random_rotation='False'"], "random_rotation: must be True or False"),
])
def test_bad_arguments_are_one_error_line(argv, message, capsys):
    assert evaluate.main([*BASE, *argv]) == 2
    assert message in _one_error_line(capsys)


def test_ppo_config_checks_are_one_error_line(tmp_path, capsys):
    assert ppo.main(["--out", str(tmp_path / "r"), "--n-steps", "0"]) == 2
    assert "n_steps: must be an integer >= 1" in _one_error_line(capsys)
    assert not (tmp_path / "r").exists()


def test_existing_outputs_need_overwrite(tmp_path, capsys, monkeypatch):
    path, csv = tmp_path / "eval.json", tmp_path / "eval.csv"
    assert evaluate.main([*BASE, "--json", str(path)]) == 0
    first, first_csv = path.read_bytes(), csv.read_bytes()
    capsys.readouterr()
    with monkeypatch.context() as m:
        m.setattr(evaluate, "run_episode", lambda *a, **k: pytest.fail("an episode ran"))
        assert evaluate.main([*BASE, "--json", str(path), "--seed", "3"]) == 2
        assert "eval.json exists; pass --overwrite" in _one_error_line(capsys)
        path.unlink()  # the CSV alone stops the run too
        assert evaluate.main([*BASE, "--json", str(path), "--seed", "3"]) == 2
        assert "eval.csv exists; pass --overwrite" in _one_error_line(capsys)
    assert csv.read_bytes() == first_csv
    path.write_bytes(first)
    assert evaluate.main([*BASE, "--json", str(path), "--seed", "3", "--overwrite"]) == 0
    assert json.loads(path.read_text())["seed"] == 3 and json.loads(first)["seed"] == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["eval.csv", "eval.json"]


def test_outputs_never_follow_symbolic_links(tmp_path, capsys, monkeypatch):
    target = tmp_path / "precious.txt"
    target.write_text("keep me")
    out = tmp_path / "out"
    out.mkdir()
    # a link where the old writer put its temporary file: not touched, the JSON is written beside it
    (out / "eval.json.tmp").symlink_to(target)
    assert evaluate.main([*BASE, "--json", str(out / "eval.json")]) == 0
    assert target.read_text() == "keep me" and json.loads((out / "eval.json").read_text())["episodes"] == 1
    # a link at an output: refused before any episode, even with --overwrite
    monkeypatch.setattr(evaluate, "run_episode", lambda *a, **k: pytest.fail("an episode ran"))
    capsys.readouterr()
    (out / "eval.csv").unlink()
    (out / "eval.csv").symlink_to(target)
    assert evaluate.main([*BASE, "--json", str(out / "eval.json"), "--overwrite"]) == 2
    assert "symbolic link" in _one_error_line(capsys)
    paper = tmp_path / "paper"
    paper.mkdir()
    (paper / "table2.json").symlink_to(target)
    assert reproduce_paper.main(["--out", str(paper), "--steps", "2"]) == 2
    assert "symbolic link" in _one_error_line(capsys)
    assert target.read_text() == "keep me"
    with pytest.raises(ValueError, match="symbolic link"):
        write_json(out / "eval.csv", {})
    assert target.read_text() == "keep me"


def test_plots_folder_outputs_are_checked_too(tmp_path, capsys, monkeypatch):
    plots = tmp_path / "plots"
    plots.mkdir()
    (plots / "snapshots_nominal_none.png").write_bytes(b"old")
    monkeypatch.setattr(evaluate, "run_episode", lambda *a, **k: pytest.fail("an episode ran"))
    assert evaluate.main([*BASE, "--plots", str(plots)]) == 2
    assert "snapshots_nominal_none.png exists" in _one_error_line(capsys)


def test_reproduce_paper_refuses_to_overwrite(tmp_path, capsys):
    (tmp_path / "table2.md").write_text("mine")
    assert reproduce_paper.main(["--out", str(tmp_path), "--steps", "2"]) == 2
    assert "table2.md exists; pass --overwrite" in _one_error_line(capsys)
    assert (tmp_path / "table2.md").read_text() == "mine"


def test_check_output_cases(tmp_path):
    assert check_output(tmp_path / "new" / "deeper" / "x.json") == tmp_path / "new" / "deeper" / "x.json"
    (tmp_path / "x.json").write_text("{}")
    assert check_output(tmp_path / "x.json", overwrite=True) == tmp_path / "x.json"
    with pytest.raises(ValueError, match="exists"):
        check_output(tmp_path / "x.json")
    (tmp_path / "dangling").symlink_to(tmp_path / "nowhere")
    with pytest.raises(ValueError, match="symbolic link"):
        check_output(tmp_path / "dangling", overwrite=True)


# --- train.ppo --resume: a garbage config names the file; a skipped checkpoint is announced -------------

@pytest.fixture(scope="module")
def short_run(tmp_path_factory) -> Path:
    pytest.importorskip("stable_baselines3")
    out = tmp_path_factory.mktemp("ppo") / "run"
    code = ppo.main(["--out", str(out), "--env-options", "n_agents=2", "max_cycles=20", "--shield", "none",
                     "--copies", "1", "--n-steps", "32", "--batch-size", "32", "--n-epochs", "1",
                     "--total-timesteps", "128", "--checkpoint-every", "64", "--keep-checkpoints", "0",
                     "--net-arch", "8", "--no-progress-bar", "--no-tensorboard"])
    assert code == 0
    return out


def test_resume_with_a_garbage_config_names_the_file(short_run, tmp_path, capsys):
    out = tmp_path / "garbage"
    shutil.copytree(short_run, out)
    for text in ("{this is not json", '{"config": 3}', '["a", "list"]'):
        (out / "config.json").write_text(text)
        assert ppo.main(["--out", str(out), "--resume", "--total-timesteps", "256", "--no-progress-bar"]) == 2
        line = _one_error_line(capsys)
        assert str(out / "config.json") in line, line


def test_resume_says_which_checkpoint_it_skips(short_run, tmp_path, capsys):
    out = tmp_path / "cut"
    shutil.copytree(short_run, out)
    newest = ppo.latest_checkpoint(out)
    (newest / "meta.json").unlink()  # as if the run was killed while writing it
    res = ppo.train(ppo.PPOConfig.from_run(out, resume=True, total_timesteps=192, progress_bar=False))
    err = capsys.readouterr().err
    assert f"skipping {newest.name}" in err and "resuming from step_000000000064" in err
    assert res.num_timesteps == 192

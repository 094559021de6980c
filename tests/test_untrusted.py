"""Untrusted files are not executed: a pickle payload planted in an SB3 zip's ``data`` entry, in a
checkpoint's tensor file or in an old-style ``state.pkl`` never runs; each is a clear error, and a zip
loads only with --trust (which, as the check of the payload itself, does run it)."""

from __future__ import annotations

import base64
import io
import json
import pickle
import shutil
import zipfile
from pathlib import Path

import pytest

pytest.importorskip("stable_baselines3")
import torch

from train import evaluate, ppo


class Payload:
    """Unpickling this writes ``ran`` into ``marker``: what a crafted file could do with any code."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (Path.write_text, (self.marker, "ran"))


def _evil_zip(path: Path, marker: Path) -> Path:
    """An SB3-style zip whose ``data`` entry holds a serialised payload (SB3's json_to_data unpickles it)."""
    blob = base64.b64encode(pickle.dumps(Payload(marker))).decode()
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("data", json.dumps({"policy_class": {":type:": "x", ":serialized:": blob}}))
        z.writestr("_stable_baselines3_version", "2.9.2")
    return path


def test_evaluate_does_not_run_a_zip_payload_without_trust(tmp_path, capsys):
    marker = tmp_path / "pwned"
    evil = _evil_zip(tmp_path / "evil.zip", marker)
    argv = ["--scenario", "circle_swap", "--policy", f"ppo:{evil}", "--episodes", "1", "--no-progress-bar"]
    assert evaluate.main(argv) == 2
    err = capsys.readouterr().err
    assert "--trust" in err and "unpickles" in err
    assert not marker.exists()
    text = _help(evaluate.main, capsys)
    assert "--trust" in text and "arbitrary code" in text
    # the payload is live: with --trust SB3's loader runs it (and then fails on the rest of the file)
    assert evaluate.main([*argv, "--trust"]) == 2
    assert marker.read_text() == "ran"


def _help(main, capsys) -> str:
    with pytest.raises(SystemExit):
        main(["--help"])
    return " ".join(capsys.readouterr().out.split())


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("ppo") / "run"
    assert ppo.main(["--out", str(out), "--env-options", "n_agents=2", "max_cycles=20", "--shield", "none",
                     "--copies", "1", "--n-steps", "32", "--batch-size", "32", "--n-epochs", "1",
                     "--total-timesteps", "64", "--checkpoint-every", "64", "--net-arch", "8",
                     "--no-progress-bar", "--no-tensorboard"]) == 0
    return out


@pytest.mark.parametrize("planted", ["trainer.pt", "policy.pt"])
def test_resume_does_not_run_a_payload_in_a_tensor_file(run, tmp_path, capsys, planted):
    out = tmp_path / "run"
    shutil.copytree(run, out)
    marker = tmp_path / "pwned"
    ck = ppo.latest_checkpoint(out)
    buf = io.BytesIO()
    torch.save({"optimizer": Payload(marker)}, buf)
    (ck / planted).write_bytes(buf.getvalue())
    assert ppo.main(["--out", str(out), "--resume", "--total-timesteps", "128", "--no-progress-bar"]) == 2
    assert "unreadable" in capsys.readouterr().err
    assert not marker.exists()
    # the payload is live: torch's full unpickler would run it
    torch.load(ck / planted, weights_only=False)
    assert marker.read_text() == "ran"


def test_resume_does_not_read_an_old_pickle_checkpoint(run, tmp_path, capsys):
    out = tmp_path / "run"
    shutil.copytree(run, out)
    marker = tmp_path / "pwned"
    ck = ppo.latest_checkpoint(out)
    for f in ("trainer.pt", "trainer.json"):
        (ck / f).unlink()
    (ck / "state.pkl").write_bytes(pickle.dumps({"vec_env": Payload(marker)}))
    assert ppo.main(["--out", str(out), "--resume", "--total-timesteps", "128", "--no-progress-bar"]) == 2
    err = capsys.readouterr().err
    assert "older train.ppo" in err and "state.pkl" in err
    assert not marker.exists()


def test_the_run_folder_is_a_trusted_policy(run, capsys):
    """What train.ppo writes loads in evaluate without --trust, and its help says why."""
    code = evaluate.main(["--scenario", "circle_swap", "--env-options", "n_agents=2", "max_cycles=20",
                          "--policy", f"ppo:{run}", "--shield", "none", "--episodes", "1", "--no-progress-bar"])
    assert code == 0, capsys.readouterr().err
    assert "policy.json" in _help(evaluate.main, capsys)
    text = _help(ppo.main, capsys)
    assert "pickle" in text and "weights_only" in text

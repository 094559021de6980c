"""The README's code snippet runs and does what it says."""

import contextlib
import io
import re

import numpy as np
from pathlib import Path


def test_readme_snippet_runs():
    text = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, re.S)
    assert blocks, "the README has a python snippet"
    ns: dict = {}
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        exec(compile(blocks[0], "README.md", "exec"), ns)
    rep = ns["report"]
    assert rep.status == "solved" and rep.intervened.any()  # the two robots drive at each other
    assert buf.getvalue().startswith("solved")
    # the filter kept the NCBF condition: predicted h_dot >= -alpha (h - margin) (the secant over the period)
    assert (rep.predicted_hdot >= -(rep.pair_h - 0.1) - 1e-7).all()
    # and the pair stays above the margin over the whole held period
    assert (rep.period_bound >= np.minimum(rep.pair_distance, np.sqrt(0.1)) - 1e-9).all()


def test_readme_env_snippet_runs():
    text = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, re.S)
    assert len(blocks) >= 2
    ns: dict = {}
    exec(compile(blocks[1], "README.md", "exec"), ns)
    info = ns["infos"]["agent_0"]["shield"]
    assert {"u_nominal", "u_safe", "correction", "intervened", "h_min", "status", "fallback"} <= set(info)
    assert len(ns["env"].agents) == 6

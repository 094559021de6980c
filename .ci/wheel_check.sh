#!/usr/bin/env bash
# The package build carries the compiled kernels: build a wheel (pip's isolated build, setup.py's
# ahead-of-time step), install it with its dependencies into a fresh venv outside the source tree, and
# check that the installed package loads the kernels instead of compiling them.
set -euo pipefail
cd "$(dirname "$0")/.."
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
python3 -m pip --version >/dev/null
.venv/bin/python -m pip wheel -q . --no-deps -w "$work/wheel"
whl=$(ls "$work"/wheel/convex_nav-*.whl)
echo "wheel: $(basename "$whl")"
.venv/bin/python - "$whl" <<'PY'
import sys, zipfile
names = zipfile.ZipFile(sys.argv[1]).namelist()
need = [n for n in names if n.startswith("convex_nav/_compiled.") and n.endswith(".so")] + \
       [n for n in names if n == "convex_nav/_compiled.json"]
assert len(need) == 2, f"the wheel lacks the compiled kernels: {sorted(n for n in names if 'compiled' in n)}"
assert "-py3-none-any" not in sys.argv[1], "the wheel carries shared libraries: it must have a platform tag"
print("wheel carries:", need)
PY
python3 -m venv "$work/venv"
"$work/venv/bin/python" -m pip install -q --upgrade pip
"$work/venv/bin/python" -m pip install -q "$whl"
cd "$work"
NUMBA_CACHE_DIR="$work/cache" "$work/venv/bin/python" -c "
import convex_nav, numpy as np
from convex_nav._jit import kernel_backend
assert convex_nav.__file__.startswith('$work/venv'), convex_nav.__file__
print('installed package kernels:', kernel_backend())
assert kernel_backend() == 'compiled', kernel_backend()
env = convex_nav.parallel_env('circle_swap', n_agents=4)
env.reset(seed=0)
env.step({a: np.zeros(env.action_space(a).shape) for a in env.agents})
print('a step of the installed package: ok')
"

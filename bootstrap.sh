#!/bin/sh
# One-command set-up and run, on a machine with only Python 3.11+ and pip.
#   ./bootstrap.sh demo [ARGS...]     set up .venv if needed, then run the main job
#   ./bootstrap.sh test [ARGS...]     set up .venv if needed, then run the test suite
#   ./bootstrap.sh CMD [ARGS...]      any command inside the venv (e.g. roam-mav bench)
# Installs the package editable with every extra (train: torch, plots: matplotlib, kf:
# filterpy, campaign: ray, optuna, pyarrow) and the dev tools; the flight path needs none
# of the extras (pyproject.toml).
# torch is pinned to 2.13.0 first: that is the CPU build, where an unpinned torch pulls
# a CUDA build of several GB.
set -eu
here=$(cd "$(dirname "$0")" && pwd)
venv="${ROAM_VENV:-$here/.venv}"
py="${PYTHON:-python3}"
stamp="$venv/.roam-installed"
want=$(cat "$here/pyproject.toml" | cksum)
if [ ! -x "$venv/bin/python" ]; then
    "$py" -m venv "$venv"
fi
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
    echo "bootstrap: installing into $venv (first run or pyproject.toml changed)"
    log="$venv/pip-install.log"
    # pip's output goes to a log, shown only if the install fails
    if ! { "$venv/bin/python" -m pip install "torch==2.13.0" &&
           "$venv/bin/python" -m pip install -e "$here[dev,train,plots,kf,campaign]"; } > "$log" 2>&1; then
        cat "$log" >&2
        echo "bootstrap: pip install failed (log: $log)" >&2
        exit 1
    fi
    echo "$want" > "$stamp"
fi
cmd="${1:-demo}"
[ $# -gt 0 ] && shift
case "$cmd" in
    demo) exec "$venv/bin/roam-mav" demo "$@" ;;
    test) cd "$here" && exec "$venv/bin/python" -m pytest "$@" ;;
    *) PATH="$venv/bin:$PATH" exec "$cmd" "$@" ;;
esac

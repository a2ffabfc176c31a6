"""The optional dependencies, each an extra of the package: what needs which, and the one-line
error where it is missing.

The flight path (``roam-mav run`` with a preset whose QP backend takes no warm start, the
SITL, ``analyze`` without plots) needs none of them:

============= ========= ==============================================================
module        extra     needed by
============= ========= ==============================================================
torch         train     the policy warm start (a policy_checkpoint, or a backend that
                        takes the policy's plan: OSQP), ``roam-mav train``
matplotlib    plots     ``reproduce``'s figures, ``analyze --out`` (its figures),
                        ``identify --plots``
filterpy      kf        the Kalman-filter observer (``observer = "kf"``)
ray           campaign  ``roam-mav sweep`` and ``tune`` on Ray (``sweep --serial``
                        runs without it)
pyarrow       campaign  the campaigns' Parquet table
optuna        campaign  ``roam-mav tune``
threadpoolctl campaign  an episode's one BLAS thread (its figures the same anywhere)
============= ========= ==============================================================
"""

from __future__ import annotations

import importlib.util

from .configio import ConfigError

EXTRAS = {"torch": "train", "matplotlib": "plots", "filterpy": "kf", "ray": "campaign",
          "pyarrow": "campaign", "optuna": "campaign", "threadpoolctl": "campaign"}
# torch is pinned to the CPU build: an unpinned torch pulls a CUDA build of several GB
HINT = {"torch": "pip install torch==2.13.0 'roam-mav[train]'"}


def installed(module: str) -> bool:
    return importlib.util.find_spec(module) is not None


def install_hint(module: str) -> str:
    extra = EXTRAS.get(module)
    if extra is None:
        return f"pip install {module}"
    return HINT.get(module, f"pip install 'roam-mav[{extra}]'")


def require(module: str, key: str, what: str, file: str | None = None, instead: str = "") -> None:
    """A ConfigError naming ``key`` (and ``file``) unless ``module`` can be imported."""
    if not installed(module):
        raise ConfigError(key, f"{what} needs {module}, which is not installed: "
                          f"{install_hint(module)}{'; or ' + instead if instead else ''}", file)

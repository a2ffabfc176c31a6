"""The autopilot's own inner-loop gains, read over the parameter protocol and compared with the
controller's model of that loop (``mpc.attitude_loop``), without sockets.

At the first HEARTBEAT the service asks for each parameter of ``PARAMS[kind]`` by name
(PARAM_REQUEST_READ; the autopilot's PARAM_VALUE answers land in the tlog as every message
from it does) and feeds the answers to :class:`AutopilotGains`. Once all have come, or
``autopilot.params_timeout_s`` after the request, the figures are final: logged, compared with
the model, and every model value off by more than ``autopilot.gain_tolerance`` is said in a
STATUSTEXT and a log line.

What the gains alone determine, and so what ``mpc.attitude_loop.from_autopilot = true`` takes:
the attitude P per axis (PX4 MC_ROLL_P, MC_PITCH_P, MC_YAW_P; ArduPilot ATC_ANG_RLL_P,
ATC_ANG_PIT_P, ATC_ANG_YAW_P: rate setpoint per rad of error, the model's ``attitude_p``).
The rate loop's P, I and D are in the autopilot's own units (PX4: normalized torque per rad/s,
its airframe's torque authority unknown here) and the hover thrust is the thrust map's, not the
MPC's; they are read, logged and reported, the hover thrust compared with the thrust map's
(``setpoint.thrust_model``), and never taken into the model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

# name -> what it is: ("attitude_p", axis), ("hover", None) or ("rate", label)
PARAMS: dict[str, dict[str, tuple[str, object]]] = {
    "px4": {
        "MC_ROLL_P": ("attitude_p", 0), "MC_PITCH_P": ("attitude_p", 1), "MC_YAW_P": ("attitude_p", 2),
        **{f"MC_{ax}RATE_{g}": ("rate", f"{ax.lower()} {g}") for ax in ("ROLL", "PITCH", "YAW")
           for g in ("P", "I", "D")},
        "MPC_THR_HOVER": ("hover", None), "THR_MDL_FAC": ("curve", None),
    },
    "ardupilot": {
        "ATC_ANG_RLL_P": ("attitude_p", 0), "ATC_ANG_PIT_P": ("attitude_p", 1),
        "ATC_ANG_YAW_P": ("attitude_p", 2),
        **{f"ATC_RAT_{ax}_{g}": ("rate", f"{ax.lower()} {g}") for ax in ("RLL", "PIT", "YAW")
           for g in ("P", "I", "D")},
        "MOT_THST_HOVER": ("hover", None), "MOT_THST_EXPO": ("curve", None),
    },
}
AXES = ("roll", "pitch", "yaw")
PLAUSIBLE_ATTITUDE_P = (0.1, 50.0)  # rate setpoint per rad: outside, not a gain we fly with


@dataclass
class AutopilotGains:
    """The answers for one autopilot kind; ``model_p`` the model's attitude P, ``hover_norm``
    the thrust map's hover thrust (normalized), ``tolerance`` the relative difference reported."""

    kind: str
    model_p: tuple[float, float, float]
    hover_norm: float
    tolerance: float
    values: dict[str, float] = field(default_factory=dict)
    t_request: float | None = None
    final: bool = False
    rejected: list[str] = field(default_factory=list)

    def __post_init__(self):
        if self.kind not in PARAMS:
            raise ValueError(f"autopilot kind must be px4 or ardupilot, got {self.kind!r}")
        self.names = list(PARAMS[self.kind])

    def requested(self, now: float) -> None:
        self.t_request = now

    def on_param_value(self, name: str, value: float) -> bool:
        """A PARAM_VALUE: True when it is one of ours and taken (a non-finite value is not)."""
        name = name.rstrip("\x00")
        if name not in PARAMS[self.kind] or self.final:
            return False
        if not math.isfinite(value):
            self.rejected.append(f"{name} = {value}")
            return False
        # a float32 on the wire: its shortest decimal (1.8, not 1.7999999523)
        self.values[name] = float(f"{float(value):.7g}")
        return True

    def missing(self) -> list[str]:
        return [n for n in self.names if n not in self.values]

    def due(self, now: float, timeout_s: float) -> bool:
        """Whether the figures are final now (all in, or the timeout since the request)."""
        if self.final or self.t_request is None:
            return False
        return not self.missing() or now - self.t_request >= timeout_s

    def attitude_p(self) -> tuple[float, float, float] | None:
        """The autopilot's attitude P per axis, if all three came and are plausible."""
        out = []
        for name, (what, ax) in PARAMS[self.kind].items():
            if what == "attitude_p":
                v = self.values.get(name)
                lo, hi = PLAUSIBLE_ATTITUDE_P
                if v is None or not lo <= v <= hi:
                    return None
                out.append((ax, v))
        return tuple(v for _, v in sorted(out))

    def differences(self) -> list[tuple[str, float, float, str]]:
        """(parameter, autopilot value, model value, what) for every compared figure off by
        more than the tolerance."""
        out = []
        for name, (what, ax) in PARAMS[self.kind].items():
            v = self.values.get(name)
            if v is None:
                continue
            if what == "attitude_p":
                ref, label = self.model_p[ax], f"mpc.attitude_loop.attitude_p[{ax}]"
            elif what == "hover" and v > 0:
                ref, label = self.hover_norm, "the thrust map's hover thrust"
            else:
                continue
            if ref > 0 and abs(v - ref) > self.tolerance * ref:
                out.append((name, v, ref, label))
        return out

    def report(self) -> str:
        """One line: every value read, and the missing ones."""
        got = ", ".join(f"{n} {self.values[n]:.4g}" for n in self.names if n in self.values)
        miss = self.missing()
        return (f"autopilot gains: {got or 'none'}"
                + (f"; not answered: {', '.join(miss)}" if miss else "")
                + (f"; refused: {', '.join(self.rejected)}" if self.rejected else ""))

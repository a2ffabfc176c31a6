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

The same reading carries what the service needs to know before it flies (the face's table,
:data:`roam_mav.modes.FACES`): on ArduPilot, GUID_OPTIONS, without whose bit 3 (8) the thrust
of SET_ATTITUDE_TARGET is read as a climb rate (:meth:`AutopilotGains.thrust_block`: the
service does not engage until it is known and set; it follows later PARAM_VALUEs of it, e.g. a
ground station's change), and MOT_THST_HOVER, the hover thrust its thrust map starts from when
the config fixes none (:meth:`AutopilotGains.hover_start`). These are asked for even with
``autopilot.read_gains = false``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from ..modes import FACES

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
PLAUSIBLE_ATTITUDE_P = (0.1, 50.0)  # rate setpoint per rad: outside, not a gain we fly with
PLAUSIBLE_HOVER = (0.05, 0.95)      # normalized hover thrust: outside, not one we start from


def required(kind: str) -> list[str]:
    """The parameters the service reads before it flies on this autopilot (read_gains or not)."""
    face = FACES[kind]
    return ([face.thrust_param] if face.thrust_param else []) + (
        [face.hover_param] if face.hover_from_param else [])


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
    read_gains: bool = True  # False: only the required parameters (:func:`required`)

    def __post_init__(self):
        if self.kind not in PARAMS:
            raise ValueError(f"autopilot kind must be px4 or ardupilot, got {self.kind!r}")
        self.face = FACES[self.kind]
        gains = list(PARAMS[self.kind]) if self.read_gains else []
        self.names = gains + [n for n in required(self.kind) if n not in gains]

    def requested(self, now: float) -> None:
        self.t_request = now

    def on_param_value(self, name: str, value: float) -> bool:
        """A PARAM_VALUE: True when it is one of ours and taken (a non-finite value is not).
        The thrust option is followed after the figures are final too."""
        name = name.rstrip("\x00")
        if name not in self.names or (self.final and name != self.face.thrust_param):
            return False
        if not math.isfinite(value):
            self.rejected.append(f"{name} = {value}")
            return False
        # a float32 on the wire: its shortest decimal (1.8, not 1.7999999523)
        self.values[name] = float(f"{float(value):.7g}")
        return True

    def thrust_block(self) -> str | None:
        """Why the service must not fly on this autopilot's reading of thrust (None: it may):
        the thrust option not known yet, not answered, or without its bit."""
        f = self.face
        if f.thrust_param is None:
            return None
        v = self.values.get(f.thrust_param)
        if v is None:
            return (f"{f.thrust_param} not answered: thrust may be read as a climb rate"
                    if self.final else f"waiting for {f.thrust_param}")
        if not self.final:
            return "waiting for the autopilot's parameters"
        if not f.thrust_is_thrust(v):
            return (f"{f.thrust_param} {int(v)} lacks bit {f.thrust_bit.bit_length() - 1} "
                    f"({f.thrust_bit}): thrust would be a climb rate")
        return None

    def hover_start(self) -> float | None:
        """The autopilot's hover thrust to start the thrust map from (None: none to take)."""
        if not self.face.hover_from_param:
            return None
        v = self.values.get(self.face.hover_param)
        lo, hi = PLAUSIBLE_HOVER
        return v if v is not None and lo <= v <= hi else None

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

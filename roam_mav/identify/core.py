"""``identify``: the fits of :mod:`.fit` on one or more logs, as the project's config keys.

Keys (``roam_mav.config``): ``vehicle.mass_kg`` (given, or the base preset's: the log tells
thrust per mass only), ``vehicle.thrust_max_n`` (mass x the thrust scale s: normalized 1.0,
the service's ``setpoint.thrust_model = "linear"``), ``vehicle.drag_n_s_m``,
``mpc.attitude_loop.attitude_p``, ``.rate_tau_s``, ``.rotor_lag_s``. Figures the project has no
key for go under ``identified.``: ``hover_thrust`` (normalized; the service's
``setpoint.hover_throttle`` with ``thrust_model = "hover"``), ``thrust_accel_m_s2`` (s),
``thrust_curve_factor`` (F of PX4's THR_MDL_FAC / ArduPilot's MOT_THST_EXPO form).
Several logs: each is fitted alone and the figures are combined by inverse-variance weighting.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from roam_mav.logs import FlightLog

from . import fit as F

AXES = F.AXES


@dataclass
class Identification:
    logs: list[str]
    params: dict[str, dict] = field(default_factory=dict)     # config key -> {value, std, fit}
    segments_used: list = field(default_factory=list)
    excluded: list = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    mass_kg: float | None = None
    mass_given: bool = False
    series: list = field(default_factory=list)                # per log: fit series for the plots

    def value(self, key):
        p = self.params.get(key)
        return None if p is None else p["value"]

    def to_dict(self) -> dict:
        return {"logs": self.logs, "params": self.params, "segments_used": self.segments_used,
                "excluded": self.excluded, "notes": self.notes}


MIN_R2 = 0.5  # a fit that explains less of the variance than this identifies nothing
MAX_REL_STD = 0.5  # nor one whose std exceeds this fraction of its value


LEVEL_RMS_M_S2 = 1.0   # the hover level alone: residual rms below this, and
LEVEL_REL_STD = 0.05   # a relative std below this


def _gate(p: F.Param, level: bool = False) -> F.Param:
    """A value whose fit explains less than MIN_R2 of the variance is not identified (the
    attempted value stays in the fit, for the record). ``level``: the hover thrust and thrust
    scale, which are a level, not a response: in a flight whose thrust varies only to cancel a
    disturbance (an ordinary closed-loop flight) the command's variations explain nothing of
    the vertical acceleration, yet the mean ratio of the two is the hover level; it is kept
    when the residual is small and the relative std low, marked ``level only``."""
    r2 = p.fit.get("r2") if isinstance(p.fit, dict) else None
    if (level and p.value is not None and r2 is not None and r2 < MIN_R2
            and p.fit.get("rms_m_s2", math.inf) < LEVEL_RMS_M_S2 and p.std is not None
            and p.std < LEVEL_REL_STD * abs(p.value)):
        return F.Param(p.value, p.std, {**p.fit, "quality": "level only: the thrust command's "
                                        f"variations do not explain the vertical acceleration (R^2 "
                                        f"{r2} < {MIN_R2}); the level is the mean ratio"})
    if (p.value is not None and p.std is not None and math.isfinite(p.std)
            and p.std > MAX_REL_STD * abs(p.value) and (r2 is not None and r2 >= MIN_R2)):
        return F.Param(None, None, {"reason": f"too uncertain (std {p.std:.3g} over "
                                    f"{MAX_REL_STD:g} of the value)", "attempted": p.value,
                                    "attempted_std": p.std, **p.fit})
    if p.value is not None and (r2 is None or not math.isfinite(r2) or r2 < MIN_R2):
        return F.Param(None, None, {"reason": f"the fit explains too little (R^2 {r2} < {MIN_R2})",
                                    "attempted": p.value, "attempted_std": p.std, **p.fit})
    return p


def _combine(items: list[F.Param], level: bool = False) -> F.Param:
    items = [_gate(p, level) for p in items]
    ok = [p for p in items if p.value is not None]
    if not ok:
        return items[0] if items else F.Param(None, None, {"reason": "no log"})
    if len(ok) == 1:
        return ok[0]
    w = np.array([1.0 / max(p.std or 1e-9, 1e-9) ** 2 for p in ok])
    v = np.array([p.value for p in ok])
    val = float(np.sum(w * v) / np.sum(w))
    std = float(math.sqrt(1.0 / np.sum(w)))
    return F.Param(val, std, {"combined_from": len(ok), "per_log": [p.to_dict() for p in ok]})


def identify_one(log: FlightLog) -> dict:
    s = F.prepare(log)
    excluded = list(s.excluded)
    thrust = F.fit_thrust(s, excluded)
    lag = thrust["rotor_lag"].value
    att = F.fit_attitude(s, lag, excluded)
    drag = F.fit_drag(s, thrust["thrust_accel"].value, lag)
    return {"samples": s, "thrust": thrust, "attitude": att, "drag": drag, "excluded": excluded}


def identify(logs: list[FlightLog], mass_kg: float | None = None, base_mass_kg: float = 0.65,
             gravity: float = F.G) -> Identification:
    out = Identification(logs=[lg.path for lg in logs])
    per = []
    for lg in logs:
        r = identify_one(lg)
        per.append(r)
        for seg in r["samples"].segments:
            out.segments_used.append({"log": lg.path, **seg})
        for e in r["excluded"]:
            out.excluded.append({"log": lg.path, **e})
        out.series.append({"log": lg.path, "thrust": r["thrust"].get("_series"),
                           **{ax: r["attitude"][ax].get("_series") for ax in AXES}})
        for n in lg.notes:
            out.notes.append(f"{lg.path}: {n}")
    out.mass_given = mass_kg is not None
    m = mass_kg if mass_kg is not None else base_mass_kg
    out.mass_kg = m
    if not out.mass_given:
        out.notes.append(f"mass not given (--mass-kg): the base preset's {m} kg is written; a log "
                         "tells thrust and drag per mass only, which is what the model uses")

    def comb(get, level=False):
        return _combine([get(r) for r in per], level)

    sa = comb(lambda r: r["thrust"]["thrust_accel"], level=True)
    hov = comb(lambda r: r["thrust"]["hover_thrust"], level=True)
    lag = comb(lambda r: r["thrust"]["rotor_lag"])
    if lag.value is None:  # the attitude fits' own lag, where the thrust could not tell it
        lags = [r["attitude"][ax]["rotor_lag"] for r in per for ax in ("roll", "pitch")
                if "rotor_lag" in r["attitude"][ax]]
        if lags:
            lag = _combine(lags)
            lag.fit = {**lag.fit, "from": "the roll and pitch fits"}
    curve = comb(lambda r: r["thrust"]["curve_factor"])
    kz = comb(lambda r: r["thrust"]["kz_per_mass"])
    P = out.params
    P["identified.hover_thrust"] = hov.to_dict()
    P["identified.thrust_accel_m_s2"] = sa.to_dict()
    P["identified.thrust_curve_factor"] = curve.to_dict()
    own = {k: v for lg in logs for k, v in lg.params.items()
           if k in ("MPC_THR_HOVER", "THR_MDL_FAC", "MOT_THST_HOVER", "MOT_THST_EXPO", "CTUN.ThH")}
    if own:
        P["identified.autopilot_own"] = {"value": own, "std": None,
                                         "fit": {"source": "the log's parameters (for comparison)"}}
    if sa.value is not None:
        P["vehicle.thrust_max_n"] = {"value": m * sa.value, "std": m * sa.std, "fit": sa.fit}
    else:
        P["vehicle.thrust_max_n"] = {"value": None, "std": None, "fit": sa.fit}
    P["vehicle.mass_kg"] = {"value": m, "std": None,
                            "fit": {"source": "--mass-kg" if out.mass_given else "the base preset"}}
    P["mpc.attitude_loop.rotor_lag_s"] = lag.to_dict()
    drags = [comb(lambda r, a=a: r["drag"][a]) for a in ("x", "y")] + [kz]
    P["vehicle.drag_n_s_m"] = {"value": [None if d.value is None else m * d.value for d in drags],
                               "std": [None if d.std is None else m * d.std for d in drags],
                               "fit": [d.fit for d in drags]}
    for key in ("attitude_p", "rate_tau_s"):
        ps = [comb(lambda r, a=a, k=key: r["attitude"][a][k]) for a in AXES]
        P[f"mpc.attitude_loop.{key}"] = {"value": [p.value for p in ps], "std": [p.std for p in ps],
                                         "fit": [p.fit for p in ps]}
    return out

"""``roam-mav train``: the direction-conditioned warm-start policy of Algorithm 1, on the CPU.

Tasks (Algorithm 1): directions v_i spread evenly over the sphere (a Fibonacci lattice), a
goal x_g = x0 + alpha v_i at a random distance alpha, and - beyond the paper's fixed goal, so
that the policy sees references like the ones it meets at runtime - a reference that starts at
x_g and moves at a constant velocity c (zero for a share of the tasks), with a reference yaw and
a constant disturbance estimate d_hat drawn per episode. The state x0 is near rest.

Episodes run on the nominal dynamics the MPC predicts with, x(k+1) = A x(k) + B u(k) + E d_hat
(the linear, ZOH-discretized hover model at yaw 0, with the config's input model:
``mpc.input_model = "attitude"`` linearizes through ``mpc.attitude_loop`` and the actions are
[T, phi_sp, theta_sp, r_sp], inputs.py; features.py explains the heading frame). The expert is
the configured MPC itself (the ROAM controller's cost, solved exactly by DAQP). The disturbance
estimate of a task enters as the controller feeds it (``controllers.roam.disturbance_feed =
"linear"``: the angular channels are zero).
Behaviour: the first round follows the expert, later rounds the actor (DAgger), both with
Gaussian exploration noise and clipped to the bounds. Every visited state is labelled with the
expert's whole plan: the M pairs (predicted state x_i, its reference, u_{i-1}, tau = i) ->
U*_i teach the rollout of Eq. (17) to reproduce the plan.

Hybrid objective (Algorithm 1, Section IV-A): the reward
r = -||x(k+1) - r(k+1)||^2 - lambda_r ||(u - u_exp) / sigma_u||^2 (the goal x_g of the paper is
the moving reference point here; actions normalized per channel); a critic Q(obs, a) learned by
TD(0) with target networks; the actor minimizes lambda ||(pi - u_exp)/sigma_u||^2 - eta Q / |Q|
(TD3+BC-style normalization of Q), imitation dominant (lambda = 1, eta small).

Output: a checkpoint (checkpoint.py) and a final report: imitation error against the expert on
held-out tasks (first action and the rolled-out plan), critic TD loss, wall time.

Where: ``--out PATH``, else ``out/train/policy_<config name>.pt`` under the current directory.
The shipped checkpoints (roam_mav/data/) are written only when ``--out`` names one of them.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from .. import __version__
from ..config import load_config
from ..model import NU, Params
from .checkpoint import DATA_DIR, FORMAT, FORMAT_VERSION, SHIPPED, config_blob, save_checkpoint
from .features import DUAL_DIM, OBS_DIM, act_names, check_isotropic, dual_names, obs_names, observations
from .inputs import action_units, input_model, nominal_problem

DEFAULTS = dict(steps=12000, directions=32, episodes=2, episode_steps=75, rounds=4,
                hidden=(128, 128), batch=512, lr=1e-3, gamma=0.9, eta=0.05, lam_r=0.1,
                plan_samples=10, heldout_tasks=24, dual_head=False, w_dual=1.0)


def dual_transform(y, s):
    """t = sign(y) log(1 + |y| / s) (the dual head's target space)."""
    return np.sign(y) * np.log1p(np.abs(y) / s)


def dual_inverse(t, s):
    return np.sign(t) * s * np.expm1(np.abs(t))


def fibonacci_sphere(n: int) -> np.ndarray:
    i = np.arange(n) + 0.5
    phi = np.arccos(1 - 2 * i / n)
    th = math.pi * (1 + 5 ** 0.5) * i
    return np.stack([np.cos(th) * np.sin(phi), np.sin(th) * np.sin(phi), np.cos(phi)], axis=1)


class Task:
    """One episode's task: goal x_g = x0 + alpha v, reference moving at c from x_g."""

    def __init__(self, rng, v, cfg, ts):
        self.v = v
        self.alpha = rng.uniform(0.3, 1.5)
        self.c = np.zeros(3) if rng.random() < 0.3 else rng.normal(size=3) * 0.25
        self.yaw = rng.uniform(-math.radians(60), math.radians(60))
        amp = np.abs(np.asarray(cfg.disturbance.amplitude)) + 3 * np.asarray(cfg.disturbance.noise_std)
        amp = np.where(amp > 0, amp, 0.5)
        self.d = np.zeros(6) if rng.random() < 0.3 else rng.uniform(-1, 1, 6) * amp
        if cfg.controllers.roam.disturbance_feed == "linear":
            self.d[3:] = 0.0  # what the controller feeds the MPC (and the policy)
        x0 = np.zeros(12)
        x0[3:6] = rng.normal(0, 0.05, 3)
        x0[6:9] = rng.normal(0, 0.05, 3)
        x0[9:11] = rng.normal(0, 0.02, 2)
        x0[11] = rng.normal(0, 0.05)
        self.x0 = x0
        self.goal = x0[:3] + self.alpha * v
        self.ts = ts

    def reference(self, k: int, P: int) -> np.ndarray:
        """(P, 12) reference after step k: W[i] is the reference at time (k + 1 + i) ts."""
        t = (k + 1 + np.arange(P)) * self.ts
        W = np.zeros((P, 12))
        W[:, 0:3] = self.goal + t[:, None] * self.c
        W[:, 3:6] = self.c
        W[:, 11] = self.yaw
        return W


class Trainer:
    def __init__(self, cfg, seed: int, opts: dict, progress: bool = True):
        self.cfg, self.seed, self.o, self.progress = cfg, seed, opts, progress
        self.params = Params.from_config(cfg.vehicle)
        self.ts = cfg.mpc.ts_s
        self.penalize = cfg.controllers.roam.penalize
        # the controller's QP: the config's input model, linearized as the MPC does
        self.input_model = input_model(cfg)
        self.act_names = act_names(self.input_model)
        self.prob = nominal_problem(cfg, self.penalize, "daqp")
        self.model = self.prob.model
        self.P, self.M = self.prob.P, self.prob.M
        self.rng = np.random.default_rng(seed)
        self.dirs = fibonacci_sphere(opts["directions"])
        self.act_scale = np.maximum(np.asarray(cfg.mpc.du_max, float), 1e-9)
        self.plan_data = {k: [] for k in ("X", "W", "Up", "D", "V", "I", "Y", "Yd")}
        self.trans = {k: [] for k in ("o", "a", "r", "o2", "aexp", "done")}
        self.expert_calls = 0

    # ------------------------------------------------------------ the expert
    def expert(self, x, W, d, u_prev):
        prob = self.prob
        f = prob.gradient(x, W.reshape(-1), d, u_prev)
        lc, uc = prob.du_bounds(u_prev)
        res = prob.backend.solve(f, prob.lb, prob.ub, lc, uc)
        self.expert_calls += 1
        n = self.M * NU
        if not res.ok or res.y is None:
            from ..mpc import project_feasible

            U = project_feasible(-(prob.H_inv @ f), u_prev, prob.lb, prob.ub, prob.du, self.M)
            y = np.zeros(2 * n)
        else:
            U = np.clip(res.x, prob.lb, prob.ub)
            y = np.asarray(res.y, float)
        duals = np.hstack([y[:n].reshape(self.M, NU), y[n:].reshape(self.M, NU)])
        return U.reshape(self.M, NU), duals

    def clip_step(self, u, u_prev):
        lo = np.maximum(self.prob.lb[:NU], u_prev - self.prob.du)
        hi = np.maximum(lo, np.minimum(self.prob.ub[:NU], u_prev + self.prob.du))
        return np.minimum(np.maximum(u, lo), hi)

    # ------------------------------------------------------------ episodes
    def episode(self, task: Task, actor_np, noise: float, store: bool = True):
        """Run one episode; returns the per-step (obs0, expert action) for evaluation."""
        from .features import direction

        A, B, E = self.model.A, self.model.B, self.model.E
        x = task.x0.copy()
        u_prev = np.zeros(NU)
        d = task.d
        Ed = E @ d
        M, P = self.M, self.P
        pd = self.plan_data
        ks = self.o["plan_samples"]
        out_o, out_a = [], []
        prev = None
        for k in range(self.o["episode_steps"]):
            W = task.reference(k, P)
            v = direction(x, task.x0, W[0])
            Ustar, Dstar = self.expert(x, W, d, u_prev)
            o0 = observations(x[None], W[:1], u_prev[None], d[None], v[None], np.zeros(1), M)[0]
            if actor_np is None:
                a = Ustar[0].copy()
            else:
                a = actor_np(o0[None])[0]
            a = a + noise * self.act_scale * self.rng.standard_normal(NU)
            u = self.clip_step(a, u_prev)
            xn = A @ x + B @ u + Ed
            if store:
                # plan pairs: x_i predicted under the expert's plan
                Xp = self.prob.predict(x, Ustar.reshape(-1), d)  # (P, 12): x(k+1)..x(k+P)
                idx = np.arange(M) if ks >= M else np.concatenate(
                    [[0], self.rng.choice(np.arange(1, M), ks - 1, replace=False)])
                Xi = np.vstack([x[None], Xp[:M - 1]])[idx]
                Upi = np.vstack([u_prev[None], Ustar[:M - 1]])[idx]
                pd["X"].append(Xi)
                pd["W"].append(W[idx])
                pd["Up"].append(Upi)
                pd["D"].append(np.repeat(d[None], len(idx), 0))
                pd["V"].append(np.repeat(v[None], len(idx), 0))
                pd["I"].append(idx)
                pd["Y"].append(Ustar[idx])
                pd["Yd"].append(Dstar[idx])
                e = xn - task.reference(k, 1)[0]
                r = -float(e @ e) - self.o["lam_r"] * float(np.sum(((u - Ustar[0]) / self.act_scale) ** 2))
                if prev is not None:
                    self.trans["o2"].append(o0)
                t = self.trans
                t["o"].append(o0)
                t["a"].append(u)
                t["r"].append(r)
                t["aexp"].append(Ustar[0])
                t["done"].append(0.0)
                prev = True
            out_o.append(o0)
            out_a.append(Ustar[0])
            x, u_prev = xn, u
        if store:
            # the last transition's next observation
            W = task.reference(self.o["episode_steps"], P)
            v = direction(x, task.x0, W[0])
            self.trans["o2"].append(
                observations(x[None], W[:1], u_prev[None], d[None], v[None], np.zeros(1), M)[0])
            self.trans["done"][-1] = 1.0
        return np.array(out_o), np.array(out_a)

    def tasks(self, rng, n_per_dir):
        return [Task(rng, v, self.cfg, self.ts) for v in self.dirs for _ in range(n_per_dir)]

    # ------------------------------------------------------------ training
    def run(self) -> dict:
        import torch
        from tqdm import tqdm

        from .net import make_actor, make_critic

        o = self.o
        torch.manual_seed(self.seed)
        torch.set_num_threads(1)  # small MLPs: one thread is as fast and not disturbed by load
        t_start = time.perf_counter()
        hidden = tuple(o["hidden"])
        n_out = NU + (DUAL_DIM if o["dual_head"] else 0)
        actor = make_actor(OBS_DIM, n_out, hidden)
        critic = make_critic(OBS_DIM, NU, hidden)
        actor_t = make_actor(OBS_DIM, n_out, hidden)
        critic_t = make_critic(OBS_DIM, NU, hidden)
        actor_t.load_state_dict(actor.state_dict())
        critic_t.load_state_dict(critic.state_dict())
        opt_a = torch.optim.Adam(actor.parameters(), lr=o["lr"])
        opt_c = torch.optim.Adam(critic.parameters(), lr=o["lr"])
        total = max(1, o["steps"] // o["rounds"]) * o["rounds"]
        # cosine decay of the actor's learning rate to 1 % (regression accuracy at the end)
        sched = torch.optim.lr_scheduler.LambdaLR(
            opt_a, lambda i: 0.01 + 0.99 * 0.5 * (1 + math.cos(math.pi * min(i, total) / total)))
        norm = None
        steps_per_round = max(1, o["steps"] // o["rounds"])
        bar = tqdm(total=steps_per_round * o["rounds"], desc="train", unit="step",
                   disable=not self.progress, file=sys.stderr, mininterval=0.5)
        hist = {"imit": [], "critic": []}
        for rnd in range(o["rounds"]):
            actor_np = None
            if rnd > 0:
                actor_np = self._numpy_actor(actor, norm)
            noise = 0.3 if rnd == 0 else 0.1
            for task in self.tasks(self.rng, o["episodes"]):
                self.episode(task, actor_np, noise)
            data = self._arrays()
            if norm is None:  # normalization fixed from the first round's data
                norm = self._normalization(data)
            tens = self._tensors(data, norm)
            for _ in range(steps_per_round):
                li, lc = self._update(tens, actor, critic, actor_t, critic_t, opt_a, opt_c)
                sched.step()
                hist["imit"].append(li)
                hist["critic"].append(lc)
                bar.update(1)
                if bar.n % 50 == 0:
                    bar.set_postfix(round=rnd, imit=f"{np.mean(hist['imit'][-50:]):.4f}",
                                    td=f"{np.mean(hist['critic'][-50:]):.4f}")
        bar.close()
        train_s = time.perf_counter() - t_start
        report = self._evaluate(actor, norm)
        report.update({
            "critic_td_loss_final": float(np.mean(hist["critic"][-100:])),
            "imitation_loss_final": float(np.mean(hist["imit"][-100:])),
            "train_pairs": int(len(tens["X"])), "transitions": int(len(tens["o"])),
            "expert_solves": self.expert_calls, "wall_s": time.perf_counter() - t_start,
            "train_s": train_s,
        })
        self.actor, self.critic, self.norm = actor, critic, norm
        return report

    def _numpy_actor(self, actor, norm):
        from .net import actor_layers, numpy_forward

        layers = actor_layers({k: v.detach().numpy() for k, v in actor.state_dict().items()})
        om, os_, am, as_, _ = norm

        def f(obs):
            return numpy_forward(layers, (obs - om) / os_)[:, :NU] * as_ + am
        return f

    def _arrays(self):
        pd = {k: np.concatenate(v) for k, v in self.plan_data.items()}
        obs = observations(pd["X"], pd["W"], pd["Up"], pd["D"], pd["V"], pd["I"], self.M)
        t = {k: np.asarray(v, float) for k, v in self.trans.items()}
        return {"X": obs, "Y": pd["Y"], "Yd": pd["Yd"], **t}

    @staticmethod
    def _normalization(data):
        om = data["X"].mean(0)
        os_ = data["X"].std(0)
        os_ = np.where(os_ > 1e-6, os_, 1.0)
        am = data["Y"].mean(0)
        as_ = data["Y"].std(0)
        as_ = np.where(as_ > 1e-9, as_, 1.0)
        # duals: sparse and heavy-tailed (multipliers of the torque-rate rows reach 1e4):
        # learnt as t = sign(y) log(1 + |y| / s), s the median nonzero |y| of the channel
        yd = data["Yd"]
        s = np.array([np.median(np.abs(c[np.abs(c) > 1e-9])) if np.any(np.abs(c) > 1e-9) else 1.0
                      for c in yd.T])
        td = dual_transform(yd, s)
        ds = td.std(0)
        ds = np.where(ds > 1e-9, ds, 1.0)
        return om, os_, am, as_, (s, ds)

    @staticmethod
    def _tensors(data, norm):
        import torch

        om, os_, am, as_, ds = norm
        f = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float32)  # noqa: E731
        rs = max(1e-9, float(np.std(data["r"])))
        return {"X": f((data["X"] - om) / os_),
                "Y": f(np.hstack([(data["Y"] - am) / as_, dual_transform(data["Yd"], ds[0]) / ds[1]])),
                "o": f((data["o"] - om) / os_), "a": f((data["a"] - am) / as_),
                "r": f(data["r"] / rs), "o2": f((data["o2"] - om) / os_),
                "done": f(data["done"])}

    def _update(self, T, actor, critic, actor_t, critic_t, opt_a, opt_c):
        import torch

        o = self.o
        g = torch.Generator().manual_seed(int(self.rng.integers(2**31)))
        bi = torch.randint(len(T["X"]), (o["batch"],), generator=g)
        bt = torch.randint(len(T["o"]), (o["batch"],), generator=g)
        ob, ab, rb, o2b, db = T["o"][bt], T["a"][bt], T["r"][bt], T["o2"][bt], T["done"][bt]
        # critic: TD(0)
        with torch.no_grad():
            a2 = actor_t(o2b)[:, :NU]
            q2 = critic_t(torch.cat([o2b, a2], 1)).squeeze(1)
            target = rb + o["gamma"] * (1 - db) * q2
        q = critic(torch.cat([ob, ab], 1)).squeeze(1)
        lc = torch.mean((q - target) ** 2)
        opt_c.zero_grad()
        lc.backward()
        opt_c.step()
        # actor: imitation (dominant) - eta Q / |Q|
        pred = actor(T["X"][bi])
        li = torch.mean((pred[:, :NU] - T["Y"][bi][:, :NU]) ** 2)
        ld = torch.mean((pred[:, NU:] - T["Y"][bi][:, NU:]) ** 2) if o["dual_head"] else 0.0
        qpi = critic(torch.cat([ob, actor(ob)[:, :NU]], 1))
        lq = -qpi.mean() / qpi.abs().mean().detach().clamp_min(1e-6)
        la = li + o["w_dual"] * ld + o["eta"] * lq
        opt_a.zero_grad()
        la.backward()
        opt_a.step()
        with torch.no_grad():
            for net, tgt in ((actor, actor_t), (critic, critic_t)):
                for p, pt in zip(net.parameters(), tgt.parameters(), strict=True):
                    pt.mul_(0.995).add_(0.005 * p)
        return float(li.detach()), float(lc.detach())

    def _evaluate(self, actor, norm) -> dict:
        """Imitation error on held-out tasks (another seed), states along the expert's path."""
        rng = np.random.default_rng(self.seed + 7919)
        om, os_, am, as_, ds = norm
        f = self._numpy_actor(actor, norm)
        saved = (self.plan_data, self.trans, self.expert_calls)
        self.plan_data = {k: [] for k in self.plan_data}
        self.trans = {k: [] for k in self.trans}
        dirs = fibonacci_sphere(self.o["heldout_tasks"])
        tasks = [Task(rng, v, self.cfg, self.ts) for v in dirs]
        for t in tasks:
            self.episode(t, None, 0.0)
        data = self._arrays()
        self.plan_data, self.trans, self.expert_calls = saved
        first = data["X"][:, -1] == 0
        from .net import actor_layers, numpy_forward

        layers = actor_layers({k: v.detach().numpy() for k, v in actor.state_dict().items()})
        if not self.o["dual_head"]:
            return self._report(f, data, first, as_, None, None)
        tpred = numpy_forward(layers, (data["X"] - om) / os_)[:, NU:] * ds[1]
        dual_rmse_t = float(np.sqrt(np.mean(((tpred - dual_transform(data["Yd"], ds[0])) / ds[1]) ** 2)))
        dpred = dual_inverse(tpred, ds[0])
        big = np.abs(data["Yd"]) > ds[0]
        dual_rel = float(np.median(np.abs(dpred[big] - data["Yd"][big]) / np.abs(data["Yd"][big]))) \
            if big.any() else 0.0
        return self._report(f, data, first, as_, dual_rmse_t, dual_rel)

    def _report(self, f, data, first, as_, dual_rmse_t, dual_rel):
        pred = f(data["X"])
        err = pred - data["Y"]
        nerr = err / as_
        rep = {
            "heldout_tasks": self.o["heldout_tasks"], "heldout_pairs": int(len(err)),
            "imitation_rmse_normalized_first": float(np.sqrt(np.mean(nerr[first] ** 2))),
            "imitation_rmse_normalized_plan": float(np.sqrt(np.mean(nerr ** 2))),
            "imitation_rmse_first": dict(zip(self.act_names,
                                             np.sqrt(np.mean(err[first] ** 2, 0)).tolist(),
                                             strict=True)),
            "expert_action_std": dict(zip(self.act_names, as_.tolist(), strict=True)),
        }
        if dual_rmse_t is not None:
            rep["dual_rmse_normalized_plan"] = dual_rmse_t
            rep["dual_median_relative_error_active"] = dual_rel
        return rep

    def payload(self, report: dict, command: str) -> dict:
        import torch

        om, os_, am, as_, ds = self.norm
        t = lambda a: torch.as_tensor(np.asarray(a, float), dtype=torch.float64)  # noqa: E731
        return {
            "format": FORMAT, "format_version": FORMAT_VERSION,
            "actor": {k: v.detach().clone() for k, v in self.actor.state_dict().items()},
            "critic": {k: v.detach().clone() for k, v in self.critic.state_dict().items()},
            "hidden": list(self.o["hidden"]), "activation": "relu",
            "obs_mean": t(om), "obs_std": t(os_), "act_mean": t(am), "act_std": t(as_),
            "dual_transform": "signed_log1p", "dual_scale": t(ds[0][:DUAL_DIM]),
            "dual_mean": t(np.zeros(DUAL_DIM)), "dual_std": t(ds[1][:DUAL_DIM]),
            "input_model": self.input_model, "obs_layout": obs_names(self.input_model),
            "act_layout": list(self.act_names), "act_units": action_units(self.input_model),
            "dual_layout": dual_names(self.input_model) if self.o["dual_head"] else [],
            "outputs": NU + (DUAL_DIM if self.o["dual_head"] else 0),
            "action_bounds": {"lb": self.prob.lb[:NU].tolist(), "ub": self.prob.ub[:NU].tolist(),
                              "du": self.prob.du.tolist(), "frame": "deviation from hover trim"},
            "model_hash": self.cfg.model_hash(), "config": config_blob(self.cfg),
            "config_name": self.cfg.name, "penalize": self.penalize, "P": self.P, "M": self.M,
            "disturbance_feed": self.cfg.controllers.roam.disturbance_feed,
            "trained": {"command": command, "seed": self.seed, "version": __version__,
                        "options": {k: (list(v) if isinstance(v, tuple) else v)
                                    for k, v in self.o.items()},
                        "report": report},
        }


def train(cfg, seed: int = 0, progress: bool = True, command: str = "", **overrides):
    """Train and return (payload, report); ``overrides`` replace DEFAULTS entries."""
    opts = dict(DEFAULTS)
    unknown = set(overrides) - set(opts)
    if unknown:
        raise TypeError(f"unknown training options {sorted(unknown)}")
    opts.update(overrides)
    tr = Trainer(cfg, seed, opts, progress)
    report = tr.run()
    return tr.payload(report, command), report


DEFAULT_OUT_DIR = Path("out") / "train"


def default_out(cfg) -> Path:
    """Where a run without ``--out`` writes: ``out/train/policy_<config name>.pt`` under the
    current directory - never a shipped checkpoint, whatever the config is called."""
    return DEFAULT_OUT_DIR / f"policy_{cfg.name or 'custom'}.pt"


def shipped_paths() -> list[Path]:
    return [(DATA_DIR / f).resolve() for f in SHIPPED.values()]


def is_shipped(path: Path) -> bool:
    """``path`` is (or resolves to) one of the checkpoints shipped in roam_mav/data/."""
    return Path(path).resolve() in shipped_paths()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="roam-mav train", description=__doc__.split("\n")[0],
        epilog="Without --out the checkpoint goes to ./out/train/policy_<config name>.pt (the "
        "config's file stem or preset name). A shipped checkpoint (roam_mav/data/policy_*.pt) is "
        "replaced only when --out names it, e.g. --config tuned --out "
        "roam_mav/data/policy_tuned.pt. The path written is printed on stderr and in the JSON "
        "report (key checkpoint).")
    ap.add_argument("--config", default="tuned", help="preset name or TOML path (default tuned)")
    ap.add_argument("--out", help="checkpoint path (default: ./out/train/policy_<name>.pt; a "
                    "shipped checkpoint only when named here)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--steps", type=int, default=DEFAULTS["steps"], help="gradient steps")
    ap.add_argument("--rounds", type=int, default=DEFAULTS["rounds"], help="data rounds (DAgger)")
    ap.add_argument("--directions", type=int, default=DEFAULTS["directions"])
    ap.add_argument("--episodes", type=int, default=DEFAULTS["episodes"],
                    help="episodes per direction per round")
    ap.add_argument("--hidden", type=int, nargs="+", default=list(DEFAULTS["hidden"]))
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    args = ap.parse_args(argv)
    cfg = load_config(args.config)
    for w in check_isotropic(cfg.vehicle, cfg.mpc):
        print(f"roam-mav train: warning: heading-frame reduction approximate: {w}", file=sys.stderr)
    out = Path(args.out) if args.out else default_out(cfg)
    command = "roam-mav train " + " ".join(argv if argv is not None else sys.argv[1:])
    payload, report = train(cfg, seed=args.seed, progress=not args.quiet, command=command.strip(),
                            steps=args.steps, rounds=args.rounds, directions=args.directions,
                            episodes=args.episodes, hidden=tuple(args.hidden))
    replaced = is_shipped(out) and out.exists()
    save_checkpoint(out, payload)
    print(f"roam-mav train: wrote {out.resolve()}"
          + (" (replaced a shipped checkpoint, as --out asked)" if replaced else ""),
          file=sys.stderr)
    print(json.dumps({"checkpoint": str(out.resolve()), "config": cfg.name,
                      "input_model": payload["input_model"], "model_hash": cfg.model_hash(),
                      "seed": args.seed, **report}, indent=2))
    return 0

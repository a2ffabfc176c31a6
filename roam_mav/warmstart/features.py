"""The policy's observation and action layout (shared by training and the runtime warm start).

The MPC's first action depends on what the MPC sees: the state relative to the reference it
tracks, the reference's own motion, the input applied last step (the du cost and the du bounds
start from it) and the disturbance estimate (Eq. 26 adds it to the prediction). The policy is
conditioned on exactly that, plus the paper's direction v (Eq. 16) and the position inside the
MPC horizon (so that the rollout of Eq. 17 reproduces the MPC's *plan*, whose tail is not the
receding-horizon action):  pi(x, v) of the paper is pi(obs(x, v, ...)) here.

Frame: horizontal vectors are expressed in the heading frame of the MPC's linearization yaw
psi_l (world ENU rotated by -psi_l about z). The hover linearization at psi_l is the one at 0 in
that frame (du/dt = g theta, dv/dt = -g phi), so one policy serves every yaw bin. This is exact
when the drag and the MPC's weights are equal in x and y (both presets); ``check_isotropic``
says when it is not.

Observation (OBS_DIM = 29), for a (predicted) state x_i, the reference point W_i the MPC's cost
compares x(k+i+1) with, the input u_{i-1} applied before it:

====  ==================  ====================================================================
idx   name                meaning
====  ==================  ====================================================================
0-2   e_pos_{x,y,z}       x_i - W_i position, heading frame [m]
3-5   e_vel_{x,y,z}       x_i - W_i velocity, heading frame [m/s]
6-8   e_rate_{p,q,r}      body rates minus the reference's [rad/s]
9-10  e_{phi,theta}       roll and pitch minus the reference's [rad]
11    e_psi               yaw minus reference yaw, wrapped to (-pi, pi] [rad]
12-14 ref_vel_{x,y,z}     W_i velocity, heading frame (drag acts on the absolute velocity)
15-17 v_{x,y,z}           direction v (Eq. 16), heading frame; held over the rollout
18-21 u_prev_<input>     u_{i-1}, deviation from hover trim, in the input model's names and
                          units (inputs.py: torque [N, N m], attitude [N, rad, rad, rad/s])
22-27 d_hat_{u..r}        disturbance estimate (first three heading frame; 0 without observer)
28    tau                 i / (M - 1): position in the control horizon (0 at the current step)
====  ==================  ====================================================================

Direction v (Eq. 16): v = (x - x0) / ||x - x0|| over the position part; while the vehicle has
moved less than ``V_MIN_M`` from x0 (at the very first step the ratio is 0/0) v is the
direction from x0 to the reference point W_0 instead (the direction of the task), and zero if
that is also shorter than V_MIN_M. Training uses the same rule, with x0 the episode start and
the task direction v_i giving the goal x_g = x0 + alpha v_i.

Action (ACT_DIM = 4): the MPC's decision variable as a deviation from hover trim
[m g, 0, 0, 0], clipped to the MPC's box and du bounds: u = [T, tau_phi, tau_theta, tau_psi]
[N, N m] with ``mpc.input_model = "torque"``, [T, phi_sp, theta_sp, r_sp] [N, rad, rad, rad/s]
with ``"attitude"`` (inputs.py). The layouts are named per input model (:func:`obs_names`,
:func:`act_names`, :func:`dual_names`); OBS_NAMES, ACT_NAMES and DUAL_NAMES are the torque
model's.
Dual head (DUAL_DIM = 8): the expert QP's multipliers of the box and du rows of the same plan
step, so that the rollout gives OSQP a dual warm start too (its iterations hardly drop from a
primal guess with zero duals).
"""

from __future__ import annotations

import math

import numpy as np

from .inputs import INPUT_NAMES


def act_names(input_model: str = "torque") -> list[str]:
    return list(INPUT_NAMES[input_model])


def obs_names(input_model: str = "torque") -> list[str]:
    return ([f"e_pos_{c}" for c in "xyz"] + [f"e_vel_{c}" for c in "xyz"]
            + [f"e_rate_{c}" for c in "pqr"] + ["e_phi", "e_theta", "e_psi"]
            + [f"ref_vel_{c}" for c in "xyz"] + [f"v_{c}" for c in "xyz"]
            + [f"u_prev_{c}" for c in act_names(input_model)]
            + [f"d_hat_{c}" for c in "uvwpqr"] + ["tau"])


def dual_names(input_model: str = "torque") -> list[str]:
    """The policy's second head: the QP multipliers of the plan step's constraints, OSQP's sign
    convention (H U + f + y_box + D' y_du = 0; positive at an upper bound)."""
    a = act_names(input_model)
    return [f"y_box_{c}" for c in a] + [f"y_du_{c}" for c in a]


OBS_NAMES = obs_names("torque")
ACT_NAMES = act_names("torque")
DUAL_NAMES = dual_names("torque")
DUAL_DIM = 8
OBS_DIM = len(OBS_NAMES)
ACT_DIM = 4
V_MIN_M = 1e-3
assert OBS_DIM == 29


def heading_rotation(psi: float) -> np.ndarray:
    """2x2 rotation world ENU -> heading frame at yaw psi."""
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, s], [-s, c]])


def direction(x: np.ndarray, x0: np.ndarray, w0: np.ndarray) -> np.ndarray:
    """v of Eq. (16) with the fallback documented above (world frame, (3,))."""
    dp = np.asarray(x[:3], float) - np.asarray(x0[:3], float)
    n = float(np.linalg.norm(dp))
    if n >= V_MIN_M:
        return dp / n
    dp = np.asarray(w0[:3], float) - np.asarray(x0[:3], float)
    n = float(np.linalg.norm(dp))
    return dp / n if n >= V_MIN_M else np.zeros(3)


def linear_maps(psi_l: float, M: int):
    """Matrices with obs = Tx x + Tw w + Tu u + Td d + Tv v + Tt tau (+ yaw wrap, done on x).

    Returns (Tx (29,12), Tw (29,12), Tu (29,4), Td (29,6), Tv (29,3), Tt (29,)).
    """
    R = heading_rotation(psi_l)
    R3 = np.eye(3)
    R3[:2, :2] = R
    Tx = np.zeros((OBS_DIM, 12))
    Tw = np.zeros((OBS_DIM, 12))
    Tx[0:3, 0:3] = R3
    Tw[0:3, 0:3] = -R3
    Tx[3:6, 3:6] = R3
    Tw[3:6, 3:6] = -R3
    for j in range(6, 12):
        Tx[j, j] = 1.0
        Tw[j, j] = -1.0
    Tw[12:15, 3:6] = R3
    Tv = np.zeros((OBS_DIM, 3))
    Tv[15:18] = R3
    Tu = np.zeros((OBS_DIM, 4))
    Tu[18:22] = np.eye(4)
    Td = np.zeros((OBS_DIM, 6))
    Td[22:28] = np.eye(6)
    Td[22:25, 0:3] = R3
    Tt = np.zeros(OBS_DIM)
    Tt[28] = 1.0 / max(1, M - 1)
    return Tx, Tw, Tu, Td, Tv, Tt


def wrap_yaw_near(x: np.ndarray, psi_ref: float) -> np.ndarray:
    """x with its yaw moved onto the branch nearest psi_ref (so e_psi is in (-pi, pi])."""
    x = np.array(x, float)
    x[11] = psi_ref + (x[11] - psi_ref + math.pi) % (2 * math.pi) - math.pi
    return x


def observations(X: np.ndarray, Wr: np.ndarray, Up: np.ndarray, D: np.ndarray, V: np.ndarray,
                 idx: np.ndarray, M: int, psi_l: float = 0.0) -> np.ndarray:
    """Batched observations (N, 29) from states X (N,12), references Wr (N,12), previous inputs
    Up (N,4), disturbance estimates D (N,6), directions V (N,3) (world frame) and horizon
    indices idx (N,). Yaw is wrapped per row."""
    Tx, Tw, Tu, Td, Tv, Tt = linear_maps(psi_l, M)
    X = np.array(X, float)
    X[:, 11] = Wr[:, 11] + (X[:, 11] - Wr[:, 11] + math.pi) % (2 * math.pi) - math.pi
    return X @ Tx.T + Wr @ Tw.T + Up @ Tu.T + D @ Td.T + V @ Tv.T + np.asarray(idx, float)[:, None] * Tt


def check_isotropic(vehicle, mpc) -> list[str]:
    """Reasons the heading-frame reduction is only approximate for this config (empty: exact)."""
    out = []
    if vehicle.drag_n_s_m[0] != vehicle.drag_n_s_m[1]:
        out.append(f"drag k_x = {vehicle.drag_n_s_m[0]} != k_y = {vehicle.drag_n_s_m[1]}")
    q = mpc.q_diag
    if q[0] != q[1] or q[3] != q[4]:
        out.append("q_diag differs between x and y")
    return out

"""roam-mav: ROAM (RL warm start + AST-SMO disturbance observer + linear MPC) for multirotors.

Frames used inside the controller (the paper's, made explicit): world ENU (x East, y North,
z Up), body FLU (x Forward, y Left, z Up), ZYX Euler angles (roll phi, pitch theta, yaw psi,
yaw measured from East, counter-clockwise). MAVLink (NED/FRD) is converted in one place,
:mod:`roam_mav.frames`.

State x (12): [x y z u v w p q r phi theta psi]; position in m, world velocity in m/s, body
rates in rad/s, angles in rad. Input (4): [T tau_phi tau_theta tau_psi] in N and N m.
Disturbance d (6): accelerations added to the rows u, v, w (m/s^2, world) and p, q, r
(rad/s^2, body).
"""

import os

# pymavlink loads its MAVLink 2 module only when MAVLINK20 is in the environment as
# pymavlink.mavutil is first imported (else MAVLink 1, whose messages lack the extension
# fields). Every module of roam_mav, and of sitl (whose package imports this one), is imported
# after this line: this is the one place it is set. Whoever imports pymavlink.mavutil before
# roam_mav gets the error of roam_mav.mavwire.require_mavlink2.
os.environ.setdefault("MAVLINK20", "1")

__version__ = "0.1.0"

"""The driver's observation: what a driver perceives, as a float32 vector (layout shared by envs and drivers).

| index | name | unit | meaning |
|---|---|---|---|
| 0 | e_y | m | lateral offset of the ego centre from the right-lane centre, + left |
| 1 | e_psi | rad | heading relative to the lane direction, + left |
| 2 | yaw_rate | rad/s | ψ̇, + left |
| 3 | speed | m/s | longitudinal speed v_x |
| 4 | steering_angle | rad | steering-wheel angle θ, + left |
| 5 | steering_rate | rad/s | ω |
| 6 | torque_felt | N·m | automation (EPS motor) torque felt on the wheel, + left |
| 7 | curvature_near | 1/m | lane curvature 10 m ahead, + left |
| 8 | curvature_far | 1/m | lane curvature 30 m ahead, + left |
| 9 | visibility | m | the driver's visibility distance (fog) |
| 10 + 6·k + 0 | veh{k}_present | - | 1 if slot k holds a vehicle within the visibility distance (else the slot is 0) |
| 10 + 6·k + 1 | veh{k}_ds | m | its centre's arc-length distance ahead of the ego centre (− behind) |
| 10 + 6·k + 2 | veh{k}_l | m | its centre's lateral offset from the right-lane centre, + left (left lane +3.5) |
| 10 + 6·k + 3 | veh{k}_dv | m/s | its velocity along the ego's direction minus the ego speed (oncoming < 0) |
| 10 + 6·k + 4 | veh{k}_vl | m/s | its lateral speed, + left |
| 10 + 6·k + 5 | veh{k}_length | m | its body length |

Slots (k = 0..N_VEHICLE_SLOTS−1) are sorted by |ds|, nearest first; vehicles beyond the visibility distance are
not seen (padded with zeros).
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = [
    "OBS_NAMES", "OBS_UNITS", "N_EGO", "N_VEHICLE_SLOTS", "SLOT_SIZE", "OBS_SIZE",
    "E_Y", "E_PSI", "YAW_RATE", "SPEED", "STEERING_ANGLE", "STEERING_RATE", "TORQUE_FELT",
    "CURVATURE_NEAR", "CURVATURE_FAR", "VISIBILITY", "NEAR_PREVIEW", "FAR_PREVIEW",
    "slot", "vehicles", "observation_bounds", "assemble",
]

E_Y, E_PSI, YAW_RATE, SPEED, STEERING_ANGLE, STEERING_RATE, TORQUE_FELT = range(7)
CURVATURE_NEAR, CURVATURE_FAR, VISIBILITY = 7, 8, 9
N_EGO = 10
N_VEHICLE_SLOTS = 3
SLOT_SIZE = 6
OBS_SIZE = N_EGO + N_VEHICLE_SLOTS * SLOT_SIZE
NEAR_PREVIEW = 10.0
"""Arc length ahead at which curvature_near is sampled [m]."""
FAR_PREVIEW = 30.0
"""Arc length ahead at which curvature_far is sampled [m]."""

_EGO = [("e_y", "m"), ("e_psi", "rad"), ("yaw_rate", "rad/s"), ("speed", "m/s"), ("steering_angle", "rad"),
        ("steering_rate", "rad/s"), ("torque_felt", "N·m"), ("curvature_near", "1/m"),
        ("curvature_far", "1/m"), ("visibility", "m")]
_SLOT = [("present", "-"), ("ds", "m"), ("l", "m"), ("dv", "m/s"), ("vl", "m/s"), ("length", "m")]

OBS_NAMES: tuple[str, ...] = tuple(n for n, _ in _EGO) + tuple(
    f"veh{k}_{n}" for k in range(N_VEHICLE_SLOTS) for n, _ in _SLOT)
OBS_UNITS: tuple[str, ...] = tuple(u for _, u in _EGO) + tuple(
    u for _ in range(N_VEHICLE_SLOTS) for _, u in _SLOT)


def slot(k: int, field: str) -> int:
    """Index of ``field`` (present, ds, l, dv, vl, length) of vehicle slot ``k``."""
    return N_EGO + SLOT_SIZE * k + [n for n, _ in _SLOT].index(field)


def vehicles(obs: np.ndarray) -> np.ndarray:
    """The vehicle slots as a (N_VEHICLE_SLOTS, SLOT_SIZE) view: columns present, ds, l, dv, vl, length."""
    return np.asarray(obs)[N_EGO:].reshape(N_VEHICLE_SLOTS, SLOT_SIZE)


def observation_bounds() -> tuple[np.ndarray, np.ndarray]:
    """(low, high) float32 bounds of the observation space (physically generous, finite)."""
    ego_low = [-20.0, -np.pi, -5.0, 0.0, -20.0, -200.0, -100.0, -1.0, -1.0, 0.0]
    ego_high = [20.0, np.pi, 5.0, 80.0, 20.0, 200.0, 100.0, 1.0, 1.0, 1000.0]
    slot_low = [0.0, -1000.0, -50.0, -200.0, -50.0, 0.0]
    slot_high = [1.0, 1000.0, 50.0, 200.0, 50.0, 30.0]
    low = np.array(ego_low + slot_low * N_VEHICLE_SLOTS, dtype=np.float32)
    high = np.array(ego_high + slot_high * N_VEHICLE_SLOTS, dtype=np.float32)
    return low, high


@njit(cache=True)
def assemble(e_y: float, e_psi: float, yaw_rate: float, speed: float, steering_angle: float, steering_rate: float,
             torque_felt: float, curvature_near: float, curvature_far: float, visibility: float,
             vehicles: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """The observation as a new float32 array: the N_EGO ego entries (SI units as in the table above) clamped to
    ``low`` / ``high`` (float64, N_EGO each; NaN passes), then the vehicle slots ``vehicles`` (float64,
    N_VEHICLE_SLOTS·SLOT_SIZE, already clamped: ``World.perception_flat``). Compiled: one call per env step."""
    out = np.empty(OBS_SIZE, dtype=np.float32)
    ego = (e_y, e_psi, yaw_rate, speed, steering_angle, steering_rate, torque_felt, curvature_near, curvature_far,
           visibility)
    for i in range(N_EGO):
        v, lo, hi = ego[i], low[i], high[i]
        out[i] = lo if v < lo else (hi if v > hi else v)
    for i in range(OBS_SIZE - N_EGO):
        out[N_EGO + i] = vehicles[i]
    return out

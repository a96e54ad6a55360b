"""What the real nuScenes LiDAR reports next to itself: ego-body returns and no-return placeholders.

A real nuScenes sweep (HDL-32E, 20 Hz) holds one point for *every* firing: 32 rings x 1084
azimuths = 34,688 points in the reference sample, 23 % of them within 1 m of the sensor (the
devkit's `remove_close(1.0)` exists for them). Two kinds of points make up that near cloud:

* **Ego-body returns.** The lowest rings see the car's own roof right under the sensor (ring 0:
  82 % of its rays, ring 4: 47 %, ring 6: 12 % in the reference sample). They are real echoes with
  ordinary intensities (median 25, 95th percentile 82, never above 100).
* **No-return placeholders.** A firing without an echo (the sky for the upper rings, too far, too
  dark) is still written, as a zero-range point at the sensor. Most carry a fixed per-ring code
  as intensity (ring 31: 17, ring 28: 3, ...; 95 % of the sky placeholders); a weak echo that the
  sensor rejected keeps a broad intensity (the "weak echo" table below).

nuScenes motion-compensates every point to the sensor pose at the end of the sweep. A point fixed
to the moving sensor (a body return, a zero-range placeholder) fired a time dt before the sweep
end therefore lands `speed * dt` *behind* the sensor: the reference sample's placeholders lie on
one line along the ego's -x axis, from 0.45 m behind the sensor (first column, at 9 m/s) to 0 m
(last column). Scene points need no such shift here: the synthetic world is one static snapshot
at the sweep-end time, which is what compensation reconstructs.

All constants were fitted to the per-ring statistics of the reference sample
(shared/nuscenes-sample, LIDAR_TOP of scene-0061's first keyframe); the quantile tables are its
5 % quantiles, so intensities are drawn by inverse-CDF interpolation.
"""

from __future__ import annotations

import numpy as np

from mjpbench.presets import LIDAR_SWEEP_PERIOD_S

# nuScenes LIDAR_TOP spins at 20 Hz.
SWEEP_PERIOD_S = LIDAR_SWEEP_PERIOD_S

# Per ring (0 = lowest), the probability that a ray blocked by the ego body returns nothing
# (a placeholder instead of a body return): placeholders / (placeholders + body returns) of
# rings 0-2 of the reference sample (147/893, 100/773, 24/649); above ring 2 it is ~0.
EGO_NO_RETURN_BY_RING: tuple[float, ...] = (0.165, 0.129, 0.037)

# The intensity code of a placeholder, per ring: the most common placeholder intensity of the
# rings that have enough placeholders in the reference sample (0-2 under the roof, 20-31 the sky).
# Rings 3-19 never lack a return there except by weak echoes (which carry no code), so they get
# the most common code overall (3); it is only used if such a ring is blocked without a return.
NO_RETURN_CODES: tuple[int, ...] = (17, 9, 8) + (3,) * 17 + (4, 3, 1, 9, 3, 3, 3, 10, 3, 11, 9, 17)
# Share of code-carrying placeholders among sky / blocked no-returns (rings 0-2 and 22-31 of the
# reference sample, after setting aside the expected weak echoes); the rest are weak echoes.
NO_RETURN_CODE_SHARE = 0.95

# 5 % quantiles (0 %, 5 %, ..., 100 %) of the intensity of body returns (3,636 points).
BODY_INTENSITY_QUANTILES: tuple[float, ...] = (
    1, 5, 7, 9, 10, 13, 15, 19, 21, 23, 25, 26, 26, 29, 33, 40, 48, 55, 64, 82, 100,
)
# 5 % quantiles of the intensity of placeholders that carry no code (782 points): rays whose weak
# echo was rejected (dark or far surfaces), and a few sky rays.
WEAK_ECHO_INTENSITY_QUANTILES: tuple[float, ...] = (
    2, 4, 7, 19, 24, 30.25, 36, 45, 55, 61, 66, 76, 82.6, 92, 100, 100, 100, 109.85, 123, 137, 255,
)


def compensation_offsets(
    lidar_to_ego: np.ndarray, column: np.ndarray, azimuth_steps: int, ego_speed: float
) -> np.ndarray:
    """(N, 3) LiDAR-frame shift that motion compensation gives a sensor-fixed point fired in
    azimuth column `column` (0 fires first, the sweep ends after column azimuth_steps - 1), for an
    ego driving straight along its +x axis at `ego_speed` m/s on flat ground.

    >>> import numpy as np
    >>> off = compensation_offsets(np.eye(4), np.array([0, 1]), 2, 10.0)
    >>> off.tolist()
    [[-0.5, 0.0, 0.0], [-0.25, 0.0, 0.0]]
    """
    remaining = SWEEP_PERIOD_S * (1.0 - np.asarray(column, dtype=np.float64) / azimuth_steps)
    # The sensor's later pose is ahead of where it fired: the point falls behind, along ego -x.
    backward_in_lidar = lidar_to_ego[:3, :3].T @ np.array([-1.0, 0.0, 0.0])
    return (ego_speed * remaining)[:, None] * backward_in_lidar[None, :]


def sample_quantile_table(table: tuple[float, ...], u: np.ndarray) -> np.ndarray:
    """Inverse-CDF draw: values at probabilities `u` in [0, 1) by linear interpolation between the
    equally spaced quantiles `table` (table[0] at 0, table[-1] at 1).

    >>> sample_quantile_table((0.0, 10.0, 20.0), np.array([0.0, 0.25, 0.75])).tolist()
    [0.0, 5.0, 15.0]
    """
    grid = np.linspace(0.0, 1.0, len(table))
    return np.interp(u, grid, np.asarray(table, dtype=np.float64))


def ego_no_return_probability(ring: np.ndarray) -> np.ndarray:
    """Per-ray probability that a ray of ring `ring` blocked by the ego body gives no echo."""
    table = np.zeros(max(int(np.max(ring, initial=0)) + 1, len(EGO_NO_RETURN_BY_RING)))
    table[: len(EGO_NO_RETURN_BY_RING)] = EGO_NO_RETURN_BY_RING
    return table[ring]


def body_intensity(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n,) integer-valued intensities of ego-body returns, as the reference sample's."""
    return np.round(sample_quantile_table(BODY_INTENSITY_QUANTILES, rng.random(n)))


def placeholder_intensity(rng: np.random.Generator, ring: np.ndarray, weak_echo: np.ndarray) -> np.ndarray:
    """Intensities of placeholders of rings `ring`: rays with a rejected weak echo (`weak_echo`
    True) keep a weak-echo intensity; the others carry their ring's code, except a share of
    1 - NO_RETURN_CODE_SHARE that also shows a weak echo."""
    n = len(ring)
    codes = np.asarray(NO_RETURN_CODES, dtype=np.float64)[ring]
    echo = np.round(sample_quantile_table(WEAK_ECHO_INTENSITY_QUANTILES, rng.random(n)))
    uses_echo = weak_echo | (rng.random(n) >= NO_RETURN_CODE_SHARE)
    return np.where(uses_echo, echo, codes)

"""Head-pose sampling for still images and smooth head trajectories for synthetic video.

Angles are degrees, ``(pitch, yaw, roll)`` in the project convention (``asgpose.geometry``):
``R = Rz(roll) @ Ry(yaw) @ Rx(pitch)``; positive yaw turns the face toward the image's left,
positive pitch looks up, positive roll tips the top of the head toward the image's right.

Still-image density (:func:`sample_pose`). Each angle is drawn independently from

    p(a) = w * U(-A, A) + (1 - w) * N_trunc(0, sigma; -A, A)

with the half-ranges ``A`` and widths ``sigma`` of :data:`POSE_PRIOR`:

    ========  =====  =======  ======
    angle       A    sigma      w
    ========  =====  =======  ======
    pitch      90      18      0.25
    yaw        99      35      0.40
    roll       90      15      0.20
    ========  =====  =======  ======

The Gaussian part puts most mass near frontal (where real faces are), the uniform part keeps
profiles and extreme tilts covered: |yaw| > 60 gets about 21 % of the samples, |pitch| > 45
about 13 %, |roll| > 45 about 10 %. Yaw may exceed 90 (as in AFLW's labels); the Euler triple stays
the exact generator of ``R`` (``euler_deg_to_matrix(angles) == R``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class AnglePrior:
    """Mixture of a uniform on ``[-limit, limit]`` and a truncated centred Gaussian."""

    limit: float
    sigma: float
    uniform_weight: float


#: Per-angle priors in (pitch, yaw, roll) order; see the module docstring.
POSE_PRIOR: tuple[AnglePrior, AnglePrior, AnglePrior] = (
    AnglePrior(90.0, 18.0, 0.25),
    AnglePrior(99.0, 35.0, 0.40),
    AnglePrior(90.0, 15.0, 0.20),
)


#: A prior nearer photos and videos of people (session 17's A/B, ``--pose-prior photo``): the
#: same yaw, and pitch and roll drawn mostly from narrower Gaussians, keeping extreme tilts
#: but rarely (|pitch| > 45 about 4 % of samples against 13 %). The hypothesis: a short run
#: spends fewer samples on tilts that photos rarely show and reads in-range pitch better.
PHOTO_POSE_PRIOR: tuple[AnglePrior, AnglePrior, AnglePrior] = (
    AnglePrior(90.0, 15.0, 0.08),
    AnglePrior(99.0, 35.0, 0.40),
    AnglePrior(90.0, 12.0, 0.08),
)
#: The other way (session 17's second A/B, ``--pose-prior flat-pitch``): the photo prior made
#: short runs read real pitch flatter, as if a narrow prior pulled uncertain faces to 0, so
#: this one widens the pitch Gaussian (sigma 30: at 20 deg, 80 % of the density at 0 against
#: 54 %); |pitch| > 45 about 22 % of samples.
FLAT_PITCH_POSE_PRIOR: tuple[AnglePrior, AnglePrior, AnglePrior] = (
    AnglePrior(90.0, 30.0, 0.25),
    AnglePrior(99.0, 35.0, 0.40),
    AnglePrior(90.0, 15.0, 0.20),
)
#: Still-image priors by name (``asgpose synth --pose-prior``); "wide" is :data:`POSE_PRIOR`,
#: which every engine version draws unless told otherwise.
POSE_PRIORS: dict[str, tuple[AnglePrior, AnglePrior, AnglePrior]] = {
    "wide": POSE_PRIOR, "photo": PHOTO_POSE_PRIOR, "flat-pitch": FLAT_PITCH_POSE_PRIOR}
DEFAULT_POSE_PRIOR = "wide"


def pose_prior(name: str) -> tuple[AnglePrior, AnglePrior, AnglePrior]:
    """The prior called ``name`` (:data:`POSE_PRIORS`), or ValueError naming the choices."""
    if name not in POSE_PRIORS:
        raise ValueError(f"pose prior must be one of {', '.join(POSE_PRIORS)}, not {name!r}")
    return POSE_PRIORS[name]


def _sample_angle(prior: AnglePrior, rng: np.random.Generator, n: int) -> np.ndarray:
    uni = rng.uniform(-prior.limit, prior.limit, size=n)
    # Truncation by resampling is exact; the loop ends fast since sigma << limit.
    gau = rng.normal(0.0, prior.sigma, size=n)
    bad = np.abs(gau) > prior.limit
    while bad.any():
        gau[bad] = rng.normal(0.0, prior.sigma, size=int(bad.sum()))
        bad = np.abs(gau) > prior.limit
    pick = rng.random(n) < prior.uniform_weight
    return np.where(pick, uni, gau)


def sample_poses(n: int, rng: np.random.Generator,
                 prior: tuple[AnglePrior, AnglePrior, AnglePrior] = POSE_PRIOR) -> np.ndarray:
    """``n`` poses from the mixture prior. -> ``(n, 3)`` (pitch, yaw, roll) degrees."""
    return np.stack([_sample_angle(p, rng, n) for p in prior], axis=-1)


def sample_pose(rng: np.random.Generator,
                prior: tuple[AnglePrior, AnglePrior, AnglePrior] = POSE_PRIOR) -> np.ndarray:
    """One pose from the mixture prior. -> ``(3,)`` (pitch, yaw, roll) degrees."""
    return sample_poses(1, rng, prior)[0]


# --------------------------------------------------------------------------------------------
# Smooth trajectories for video.

#: Peak angular speed a behaviour may ask for (deg/s): brisk real head turns reach ~200-300.
MAX_SPEED_DEG_S = 160.0
#: Soft limits of the video trajectories: a person in front of a camera, not a still's prior.
VIDEO_LIMITS = np.array([50.0, 80.0, 40.0])


def _min_jerk(s: np.ndarray) -> np.ndarray:
    """Minimum-jerk blend 0 -> 1 on ``s`` in [0, 1]: zero speed and acceleration at both ends."""
    s = np.clip(s, 0.0, 1.0)
    return s ** 3 * (10.0 - 15.0 * s + 6.0 * s * s)


def _behaviour_keys(name: str, base: np.ndarray, rng: np.random.Generator) -> list[np.ndarray]:
    """Key poses (after the current one) of a behaviour, ending near ``base``."""
    p, y, r = base
    if name == "turn":
        return [np.array([p + rng.uniform(-8, 8), rng.uniform(-75, 75), r * 0.5])]
    if name == "nod":
        amp = rng.uniform(10, 22)
        return [base + [amp, 0, 0], base - [amp * 0.8, 0, 0], base + [amp * 0.3, 0, 0], base]
    if name == "tilt":
        return [np.array([p, y * 0.7, rng.choice([-1, 1]) * rng.uniform(15, 35)]), base * [1, 1, 0]]
    if name == "phone":  # look down at a phone on the lap or the console, then back up
        down = np.array([-rng.uniform(30, 45), y * 0.3 + rng.uniform(-15, 15), rng.uniform(-8, 8)])
        return [down, down + rng.uniform(-3, 3, 3), base]
    if name == "mirror":  # check a side or the rear-view mirror: big yaw, slight pitch up
        side = rng.choice([-1, 1])
        mirror = np.array([rng.uniform(0, 12), side * rng.uniform(45, 70),
                           side * rng.uniform(0, 8)])
        return [mirror, mirror + rng.uniform(-2, 2, 3), base]
    if name == "shake":
        amp = rng.uniform(12, 25)
        return [base + [0, amp, 0], base - [0, amp, 0], base + [0, amp * 0.4, 0], base]
    return [base + rng.normal(0, [3, 4, 2])]  # "hold": small drift


BEHAVIOURS = ("hold", "turn", "nod", "tilt", "phone", "mirror", "shake")
_BEHAVIOUR_P = np.array([0.25, 0.2, 0.12, 0.12, 0.1, 0.12, 0.09])


def _segment_seconds(a: np.ndarray, b: np.ndarray, rng: np.random.Generator) -> float:
    """Duration of a min-jerk move a -> b that keeps the peak speed under the limit."""
    # Peak speed of a min-jerk move is 1.875 * distance / duration.
    dist = float(np.max(np.abs(b - a)))
    t_min = 1.875 * dist / (0.8 * MAX_SPEED_DEG_S)
    return max(t_min * rng.uniform(1.0, 2.0), rng.uniform(0.25, 0.6))


def trajectory(seconds: float, fps: float, rng: np.random.Generator,
               start: np.ndarray | None = None) -> np.ndarray:
    """A smooth head-pose trajectory. -> ``(T, 3)`` (pitch, yaw, roll) degrees, T = frames.

    A chain of behaviours (holds, turns, nods, tilts, looking down at a phone, mirror checks,
    shakes), each a list of key poses joined by minimum-jerk moves whose peak speed stays below
    :data:`MAX_SPEED_DEG_S`; a low-amplitude smooth wobble is added on top.
    """
    n = max(int(round(seconds * fps)), 1)
    t = np.arange(n) / fps
    cur = np.zeros(3) if start is None else np.asarray(start, dtype=np.float64)
    keys_t, keys = [0.0], [cur]
    now = 0.0
    while now < seconds:
        name = BEHAVIOURS[rng.choice(len(BEHAVIOURS), p=_BEHAVIOUR_P)]
        for k in _behaviour_keys(name, keys[-1], rng):
            k = np.clip(k, -VIDEO_LIMITS, VIDEO_LIMITS)
            now += _segment_seconds(keys[-1], k, rng)
            keys_t.append(now)
            keys.append(k)
        now += rng.uniform(0.1, 0.8)  # rest between behaviours
        keys_t.append(now)
        keys.append(keys[-1])
    keys_t, keys = np.asarray(keys_t), np.asarray(keys)
    seg = np.clip(np.searchsorted(keys_t, t, side="right") - 1, 0, len(keys_t) - 2)
    s = (t - keys_t[seg]) / np.maximum(keys_t[seg + 1] - keys_t[seg], 1e-9)
    w = _min_jerk(s)[:, None]
    out = keys[seg] * (1 - w) + keys[seg + 1] * w
    return out + _wobble(t, rng, amp=(1.0, 1.2, 0.6))


def _wobble(t: np.ndarray, rng: np.random.Generator, amp: tuple[float, ...]) -> np.ndarray:
    """Sum of a few slow sinusoids per channel: sway that real heads never stop doing."""
    out = np.zeros((len(t), len(amp)))
    for c, a in enumerate(amp):
        for _ in range(3):
            f = rng.uniform(0.1, 0.6)
            out[:, c] += a / 3 * np.sin(2 * np.pi * f * t + rng.uniform(0, 2 * np.pi))
    return out


def position_track(seconds: float, fps: float, rng: np.random.Generator,
                   amp: float = 0.05) -> np.ndarray:
    """Smooth 2D drift in units of the frame size. -> ``(T, 2)`` (dx, dy), |d| <~ ``amp``."""
    n = max(int(round(seconds * fps)), 1)
    return _wobble(np.arange(n) / fps, rng, amp=(amp, amp * 0.6))


def angular_speed_deg_s(angles_deg: np.ndarray, fps: float) -> np.ndarray:
    """Geodesic angular speed between consecutive frames. ``(T, 3)`` -> ``(T-1,)`` deg/s."""
    from asgpose.geometry import euler_deg_to_matrix, geodesic_deg

    R = euler_deg_to_matrix(angles_deg)
    return geodesic_deg(R[:-1], R[1:]) * fps

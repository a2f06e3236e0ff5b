"""The 3D arm of a run log: ``/world/arm`` (actual angles), ``/world/arm_d`` (a translucent ghost
at the desired angles) and ``/world/arm/frames`` (link frames), at most ``fps`` frames per
simulated second; and the camera that frames the whole arm."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, Callable

import numpy as np

from ..errors import UserError
from .spec import SIM_TIME, Arm, Plan

ARM_COLOR = (255, 160, 40)            # actual: opaque orange links, white joints
GHOST_COLOR = (70, 170, 255, 90)      # desired: thinner, translucent blue


def ns_array(t: np.ndarray) -> np.ndarray:
    return np.rint(np.asarray(t, dtype=float) * 1e9).astype(np.int64).view("timedelta64[ns]")


def check_fk(arm: Arm, n: int) -> tuple[np.ndarray, float, np.ndarray]:
    """Call fk once on q = 0 to fail early on a bad shape; returns the base, the reach (sum of the
    segment lengths) and the points."""
    try:
        pts = np.asarray(arm.fk(np.zeros((1, n))), dtype=float)
    except Exception as exc:  # noqa: BLE001 - re-raised with context
        raise UserError(f"run log: arm fk failed on q = 0: {exc}") from exc
    if pts.ndim != 3 or pts.shape[0] != 1 or pts.shape[2] != 3 or pts.shape[1] < 2:
        raise UserError(f"run log: arm fk must return shape (N, n_points >= 2, 3), got {pts.shape}")
    seg = float(np.linalg.norm(np.diff(pts[0], axis=0), axis=1).sum())
    return pts[0, 0], (seg if seg > 0 and math.isfinite(seg) else 1.0), pts[0]


def camera(base: np.ndarray, reach: float, pts: np.ndarray) -> dict[str, Any]:
    """Eye position and target that show every pose the arm can reach: the sphere of radius
    ``reach`` about the base, seen from the front right and above (for a planar arm, whose
    points at q = 0 all lie in z = 0, the disc of the workspace from higher up)."""
    planar = float(np.ptp(pts[:, 2])) < 1e-9 * reach
    target = base + (np.zeros(3) if planar else np.array([0.0, 0.0, 0.25 * reach]))
    direction = np.array([0.55, -1.0, 1.5 if planar else 0.7])
    eye = target + 2.0 * reach * direction / np.linalg.norm(direction)
    return {"position": eye, "look_target": target, "eye_up": (0.0, 0.0, 1.0)}


def nice_spacing(reach: float) -> float:
    """A 1-2-5 grid spacing giving about 5 lines over the arm's reach."""
    raw = max(reach, 1e-6) / 5
    mag = 10 ** math.floor(math.log10(raw))
    return float(next(m * mag for m in (1, 2, 5, 10) if m * mag >= raw))


class ArmPoses:
    """Which rows of a run's chunks the arm is drawn at (at most ``fps`` frames per simulated
    second) and its points and link frames there. Numpy only, no rerun: the run's process
    computes them where ``fk`` lives, and the log (in process or in its writer process, see
    :mod:`cosim.log.process`) only sends them (:func:`send_poses`).

    A pose batch is plain data: ``{"t": (N,), "arms": [(path, (N, n_points, 3) float32)],
    "frames": (origins, vectors, colors, per_frame) or None}``.
    """

    def __init__(self, plan: Plan, arm: Arm, reach: float, fps: float,
                 warn: Callable[[float, str], None]) -> None:
        self.plan, self.arm, self.fps, self.warn = plan, arm, fps, warn
        self.frames = arm.frames
        self.reach = reach
        self.on = True
        self._last_frame: int | None = None
        self._last_row: np.ndarray | None = None
        self._last_row_sent = True

    def poses(self, t: np.ndarray, data: np.ndarray) -> dict[str, Any] | None:
        """The poses of one chunk (``t`` (N,), ``data`` (N, width)), or None."""
        if not self.on or not t.size:
            return None
        frame = np.floor(t * self.fps + 1e-9).astype(np.int64)
        keep = np.empty(t.size, dtype=bool)
        keep[0] = self._last_frame is None or frame[0] != self._last_frame
        keep[1:] = frame[1:] != frame[:-1]
        self._last_frame = int(frame[-1])
        # the last row is kept aside so that the end of the log can show the final pose
        self._last_row = np.concatenate([[t[-1]], data[-1]])
        self._last_row_sent = bool(keep[-1])
        idx = np.flatnonzero(keep)
        return self._draw(t[idx], data[idx]) if idx.size else None

    def last(self) -> dict[str, Any] | None:
        """The final pose, if the decimation left it out (once, at the end of the log)."""
        if not self.on or self._last_row_sent or self._last_row is None:
            return None
        row = self._last_row
        self._last_row_sent = True
        return self._draw(row[:1], row[None, 1:])

    def _draw(self, t: np.ndarray, data: np.ndarray) -> dict[str, Any] | None:
        p = self.plan
        arms = [("/world/arm", p.arm_q)] + ([("/world/arm_d", p.arm_d)] if p.arm_d is not None else [])
        out: list[tuple[str, np.ndarray]] = []
        for path, sl in arms:
            try:
                pts = np.asarray(self.arm.fk(data[:, sl]), dtype=np.float32)
                if pts.ndim != 3 or pts.shape != (t.size, pts.shape[1], 3):
                    raise ValueError(f"fk returned shape {pts.shape} for {t.size} frames")
            except Exception as exc:  # noqa: BLE001 - the animation must not stop the run
                self.warn(float(t[0]), f"arm animation stopped: fk failed: {exc}")
                self.on = False
                break
            out.append((path, pts))
        if not out:
            return None
        frames = self._frames(data[:, p.arm_q]) if self.frames is not None and self.on else None
        return {"t": np.array(t, dtype=float), "arms": out, "frames": frames}

    def _frames(self, q: np.ndarray) -> tuple[np.ndarray, ...] | None:
        """Link frames from forward kinematics as axis triads (x red, y green, z blue)."""
        try:
            F = np.stack([np.asarray(self.frames(qi), dtype=float) for qi in q])
            if F.ndim != 4 or F.shape[2:] != (4, 4):
                raise ValueError(f"frames returned shape {F.shape[1:]}, expected (n + 1, 4, 4)")
        except Exception as exc:  # noqa: BLE001 - drawing must not stop the run
            self.warn(0.0, f"link frames not drawn: {exc}")
            self.frames = None
            return None
        N, m = F.shape[:2]
        scale = 0.12 * self.reach
        origins = np.repeat(F[:, :, :3, 3], 3, axis=1)                      # (N, 3m, 3)
        vectors = (scale * np.swapaxes(F[:, :, :3, :3], 2, 3)).reshape(N, 3 * m, 3)  # columns = axes
        colors = np.tile(np.array([[230, 60, 60], [60, 200, 60], [70, 110, 240]], np.uint8), (m, 1))
        return (origins.reshape(-1, 3).astype(np.float32), vectors.reshape(-1, 3).astype(np.float32),
                np.tile(colors, (N, 1)), np.full(N, 3 * m))


def arm_styles(rr: Any, rec: Any, plan: Plan, reach: float) -> None:
    """The static look of the arm and of its ghost."""
    r = 0.02 * reach
    rec.log("/world/arm", rr.LineStrips3D.from_fields(radii=r, colors=ARM_COLOR),
            rr.Points3D.from_fields(radii=1.8 * r, colors=(240, 240, 240)), static=True)
    if plan.arm_d is not None:
        rec.log("/world/arm_d", rr.LineStrips3D.from_fields(radii=0.6 * r, colors=GHOST_COLOR),
                rr.Points3D.from_fields(radii=1.1 * r, colors=GHOST_COLOR), static=True)


def send_poses(rr: Any, rec: Any, poses: Mapping[str, Any]) -> None:
    """Send a pose batch of :class:`ArmPoses`."""
    times = [rr.TimeColumn(SIM_TIME, duration=ns_array(poses["t"]))]
    for path, pts in poses["arms"]:
        n_frames, n_points = pts.shape[0], pts.shape[1]
        rr.send_columns(path, indexes=times,
                        columns=[*rr.LineStrips3D.columns(strips=pts),
                                 *rr.Points3D.columns(positions=pts.reshape(-1, 3)).partition(
                                     np.full(n_frames, n_points))],
                        recording=rec, strict=True)
    if poses["frames"] is not None:
        origins, vectors, colors, per = poses["frames"]
        rr.send_columns("/world/arm/frames", indexes=times,
                        columns=[*rr.Arrows3D.columns(origins=origins, vectors=vectors,
                                                      colors=colors).partition(per)],
                        recording=rec, strict=True)

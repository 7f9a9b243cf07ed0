"""The track machine's visual servo (``armsm.track``): from the followed tag, the servo angles
that centre it in the wrist camera's image, once a frame.

``servo="jacobian"`` (default): the located arm-frame point, led by its arm-frame velocity over
the newest ``lead_frames`` points times ``servo_lead_s`` (feed-forward: the servos take ~0.1 s
to get where they are sent), is projected at the newest read-back joints; the pixel error
through the inverse numerical image Jacobian (servo 1 and servos 2-4 coupled as the vendor
couples them; its FK is reused while the joints stay within ``jacobian_reuse_deg`` of where it
was taken, ``ImageJacobian``) gives the servo change that centres it, clamped to
``max_step_deg`` per command and ``max_travel_deg`` from the posture where tracking began (the
anchor) and to the servo limits, added to the read-back joints. Error within the PID
deadband: nothing is sent. ``servo="pid"`` is the vendor's two PIDs on the centre error
(``armsm.servo``), kept for comparison. Changes under ``min_step_deg`` are not sent.

Pure apart from the state it keeps (PIDs, anchor, the Jacobian's cached camera poses): numbers
in, servo angles out; the machine sends them. Units: pixels (u right, v down), servo angles in
degrees, arm-frame points in mm, times in seconds. Plain floats: this runs every frame.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

from armsm.servo import JointMapping, Pid, centring_step, coupled_shift
from armsm.wristcam import Pose, WristCamera

if TYPE_CHECKING:
    from armsm.trackconfig import TrackConfig

#: the image Jacobian's forward-difference step (deg), as ``armsm.servo.image_jacobian``'s
JACOBIAN_H_DEG = 0.5


class ImageJacobian:
    """d(u, v)/d(a, s) (px/deg) of an arm-frame point: forward differences over
    ``JACOBIAN_H_DEG`` along the servo moves the servo law makes (``armsm.servo
    .image_jacobian``'s: ``a`` moves servo 1, ``s`` servos 2-4 coupled by ``mapping``), from the
    camera poses at the joints and at the two shifted joint sets. Those poses (the FK, most of
    a servo step's cost) are kept and reused while every joint stays within ``reuse_deg`` of
    where they were taken, with the point projected afresh: the Jacobian of the same point at
    joints that close differs by about as much as the forward difference's own error (~1 %).
    ``reuse_deg`` 0: taken afresh every time."""

    def __init__(self, camera: WristCamera, mapping: JointMapping, reuse_deg: float) -> None:
        self.camera = camera
        self.mapping = mapping
        self.reuse_deg = float(reuse_deg)
        self._poses: tuple | None = None  # (joints, pose there, pose at +a, pose at +s)

    @property
    def taken_at(self) -> tuple[float, ...] | None:
        """The joints (deg) where the cached camera poses were taken (None: none yet)."""
        return None if self._poses is None else self._poses[0]

    def at(self, p: Sequence[float], joints: tuple[float, ...], pose: Pose,
           uv: tuple[float, float]) -> list[list[float]]:
        """The 2 x 2 Jacobian of the arm-frame point ``p`` (mm) at ``joints`` (deg), where the
        camera is at ``pose`` and ``p`` appears at ``uv`` (px)."""
        cache = self._poses
        fresh = cache is None or len(cache[0]) != len(joints)
        if not fresh:
            tol = self.reuse_deg
            for a, b in zip(joints, cache[0]):
                if abs(a - b) > tol:
                    fresh = True
                    break
        project = self.camera.project
        h = JACOBIAN_H_DEG
        if fresh:
            m, pose_of = self.mapping, self.camera.pose
            cache = self._poses = (joints, pose, pose_of(coupled_shift(joints, m, h, 0.0)),
                                   pose_of(coupled_shift(joints, m, 0.0, h)))
            base = uv
        else:
            base = project(p, cache[1])
        ua, us = project(p, cache[2]), project(p, cache[3])
        return [[(ua[0] - base[0]) / h, (us[0] - base[0]) / h],
                [(ua[1] - base[1]) / h, (us[1] - base[1]) / h]]


class VisualServo:
    """The servo law of ``config.servo`` for the arm whose camera is ``camera`` (its
    kinematics' ``limits`` bound the servos). ``reset(anchor)`` when tracking begins; then
    ``step`` once a frame."""

    def __init__(self, config: TrackConfig, camera: WristCamera) -> None:
        self.config = config
        self.camera = camera
        self.pid_x = Pid(config.pid_x)
        self.pid_y = Pid(config.pid_y)
        self.jacobian = ImageJacobian(camera, config.mapping, config.jacobian_reuse_deg)
        #: the posture (six servo angles, deg) where tracking began: the PID law's origin, and
        #: the centre of the ``max_travel_deg`` bounds
        self.anchor: tuple[float, ...] = tuple(config.follow)
        self._t: float | None = None  # the frame time of the last step
        self._bounds: tuple | None = None  # (anchor, limits, travel, bounds)

    def reset(self, anchor: Sequence[float]) -> None:
        """Start afresh from the posture ``anchor`` (deg): PIDs reset, no previous frame."""
        self.pid_x.reset()
        self.pid_y.reset()
        self._t = None
        self.anchor = tuple(anchor)

    def step(self, t: float, error_px: tuple[float, float], command: tuple[float, ...],
             joints: tuple[float, ...] | None = None, pose: Pose | None = None,
             aim_mm: Sequence[float] | None = None,
             lead_mm_s: Sequence[float] | None = None) -> tuple[float, ...] | None:
        """The six servo angles (deg) to command for the frame exposed at ``t`` (s), or None:
        nothing to send (within the deadband, a singular Jacobian, or no servo moving by
        ``min_step_deg`` from ``command``, the angles last commanded).

        The vendor PIDs run on ``error_px`` (the detection's offset from the image centre)
        with ``config.servo == "pid"`` or without ``joints``; else the Jacobian law centres
        ``aim_mm`` (the tag's arm-frame point, mm), led by ``lead_mm_s`` (its velocity, mm/s,
        or None), from ``joints`` (read back, deg) where the camera is at ``pose``."""
        dt = 1.0 / 30.0 if self._t is None else max(1e-3, t - self._t)
        self._t = t
        cfg = self.config
        if cfg.servo == "pid" or joints is None:
            ex, ey = error_px
            ox = self.pid_x.update(ex, dt)
            oy = self.pid_y.update(ey, dt)
            out = cfg.mapping.joints(self.anchor, ox, oy)
        else:
            out = self._centre(command, joints, pose, aim_mm, lead_mm_s)
            if out is None:
                return None
        tol = cfg.min_step_deg
        for a, b in zip(out, command):
            if abs(a - b) >= tol:
                return out
        return None

    def _centre(self, command, q, pose, p, v) -> tuple[float, ...] | None:
        """Joints that centre the point ``p``: projected at the joints ``q`` the arm has now
        (camera ``pose``), after the lead ``v`` times ``servo_lead_s``; the pixel error through
        the inverse image Jacobian gives the change (rate-limited to ``max_step_deg``), added
        to ``q``, kept within ``travel_bounds``; servos 5 and 6 as in ``command``. None:
        within the PID deadband, or a singular Jacobian."""
        cfg = self.config
        if v is not None and cfg.servo_lead_s > 0:
            lead = cfg.servo_lead_s
            p = (p[0] + v[0] * lead, p[1] + v[1] * lead, p[2] + v[2] * lead)
        uv = self.camera.project(p, pose)
        err = (uv[0] - cfg.image_centre_px[0], uv[1] - cfg.image_centre_px[1])
        db = cfg.pid_x.deadband_px
        if abs(err[0]) <= db and abs(err[1]) <= db:
            return None
        jac = self.jacobian.at(p, q, pose, uv)
        step = centring_step(err, jac, gain=cfg.servo_gain, max_step_deg=cfg.max_step_deg)
        if step is None:
            return None
        da, ds = step
        m = cfg.mapping
        inc = (da, ds, ds / m.servo3_div, ds / m.servo4_div)
        out = list(command)
        for i, (lo, hi) in enumerate(self.travel_bounds()):
            v = q[i] + inc[i]
            v = lo if v < lo else v
            out[i] = hi if v > hi else v  # min(hi, max(lo, v))
        return tuple(out)

    def travel_bounds(self) -> tuple[tuple[float, float], ...]:
        """(min, max) deg of servos 1-4: their limits (the kinematics'; 0-180 without), and
        ``max_travel_deg`` from the anchor (kept while the anchor, the limits and the travel
        stay as they are)."""
        limits = getattr(self.camera.kin, "limits", None)
        a, d, b = self.anchor, self.config.max_travel_deg, self._bounds
        if b is None or b[0] is not a or b[1] is not limits or b[2] != d:
            ranges = limits.ranges() if limits is not None else ((0, 180),) * 4
            b = self._bounds = (a, limits, d, tuple(
                (max(ranges[i][0], a[i] - d), min(ranges[i][1], a[i] + d)) for i in range(4)))
        return b[3]

"""Runs recorded as MCAP for Foxglove (``armsm pick|track|camera --record run.mcap``), with
Foxglove's published protobuf schemas; the layout (topics, image codec, the metadata record)
is ``hal.mcapcam``'s, which also plays the frames back (``mcap://run.mcap``, ``armsm replay``).

``McapRecorder(path, machine, kind=...)`` subscribes to the machine's transitions and decisions
and is the run loop's hook (``on_step(machine, frame)``, ``armsm.run.run``); ``close()`` writes
the MCAP summary and puts the file in place. Nothing is encoded unless a recorder exists.

What it writes, all stamped with the machine's clock (``machine.now``, seconds -> MCAP log
time in nanoseconds; virtual on the simulators, so a recording of a simulated run is the same
every time):

* **camera frames** (``/camera/image``): ``foxglove.CompressedImage`` JPEG by default (quality
  95: 11-50 kB and ~3 ms to encode a 640 x 480 frame here, against ~0.5 MB and 50-90 ms for
  PNG on the pick simulator's noisy frames; Foxglove shows either), ``png`` for lossless
  frames (a replay then sees exactly what the machine saw) or ``raw`` (``foxglove.RawImage``,
  zstd-compressed in the file's chunks); depth as
  ``foxglove.RawImage`` ``16UC1`` (mm). Every frame the machine's vision ran on is written
  (the pick machine's perceiving frames, the track machine's looking frames, a camera node's
  frames), others at most ``image_fps`` per second of the machine's clock (the simulators
  render a frame only when its image is used, and the pick simulator's takes ~0.1 s).
* **intrinsics** (``/camera/calibration``, ``foxglove.CameraCalibration``) with every image,
  when known (the table calibration's camera model, the track configuration's intrinsics).
* **detections** (``/camera/annotations``, ``foxglove.ImageAnnotations``, frame ``camera``) with
  every image: tag outlines (LINE_LOOP, corners in AprilTag order) and ids as text, track
  centres as circles, bricks as their oriented boxes and a circle at their centre with the
  colour's name; the track machine's centring error as a line from the image centre. Empty for
  a frame the vision did not run on. Foxglove's image coordinates put (0, 0) at the top-left
  *corner* of the top-left pixel, so 0.5 px is added to armsm's pixel-centre coordinates.
* **poses** (``/tf``, ``foxglove.FrameTransforms``), in metres (armsm's millimetres / 1000) and
  quaternions: ``arm`` (the root: the arm's base frame, x forward / y left / z up on the
  Magician, the URDF base frame, +y front, on the DOFBOT) -> ``tool`` (the tool point; rotated
  about z by ``r`` on the Magician, by the base yaw on the DOFBOT), ``arm`` -> ``camera`` (the
  OpenCV optical frame: the table calibration's camera pose, or the wrist camera's from the
  joints and the hand-eye transform), ``arm`` -> ``tag_<id>`` for each tag located in that
  frame (on the table, turned by its yaw; the track machine's tag has no orientation). At most
  ``pose_fps`` per second (a pose is a round trip to a real arm), and on each located frame.
* **transitions and decisions** (``/log``, ``foxglove.Log``): ``"SRC -> DST (TRIGGER: REASON)"``
  and ``"decided TRIGGER: REASON"``, ``name`` ``KIND.transition`` / ``KIND.decision``, level
  ERROR for a fault, WARNING for a stop, a skip, a refusal or a stale observation, else INFO.
* **metadata** (record ``armsm``): ``machine`` (``pick``, ``track``, ``camera``),
  ``armsm_version``, ``clock`` (``virtual``/``wall``), ``image_format``, ``table`` (the table
  calibration file's document, JSON), ``camera`` (intrinsics, JSON), ``arm_model``,
  ``arm_start_joints`` (JSON, deg) and what the command adds (its URIs, the configuration
  file's text...); at close a record ``armsm.result`` with the counts written.

The file is written as ``PATH.part`` and renamed to ``PATH`` by ``close()``, which the commands
call in ``finally``: a run that faults or is interrupted (Ctrl-C) still leaves a complete file,
and a process killed outright leaves ``PATH.part``, which MCAP readers read from the start.
"""

from __future__ import annotations

import json
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hal.errors import HalError
from hal.mcapcam import (
    ANNOTATIONS_TOPIC,
    CALIBRATION_TOPIC,
    DEPTH_TOPIC,
    IMAGE_FORMATS,
    IMAGE_TOPIC,
    LOG_TOPIC,
    METADATA_NAME,
    TF_TOPIC,
    encode_depth,
    encode_image,
    seconds_to_ns,
    stamp,
)

#: the frame ids (see the module docstring)
ROOT_FRAME, TOOL_FRAME, CAMERA_FRAME = "arm", "tool", "camera"
#: decisions logged at WARNING level
WARNING_DECISIONS = frozenset({"skip", "refused", "stale", "presence-lost", "refuse"})


def armsm_version() -> str:
    """The installed armsm's version ("unknown" when not installed)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("armsm")
    except PackageNotFoundError:
        return "unknown"


def quaternion_from_matrix(r: Any) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a 3 x 3 rotation matrix (columns: the rotated frame's axes)."""
    m = np.asarray(r, float)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = ((m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, s / 4)
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        q = (s / 4, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s)
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        q = ((m[0, 1] + m[1, 0]) / s, s / 4, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s)
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        q = ((m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, s / 4, (m[1, 0] - m[0, 1]) / s)
    n = math.sqrt(sum(v * v for v in q))
    return tuple(float(v / n) for v in q)  # type: ignore[return-value]


def yaw_quaternion(deg: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a turn by ``deg`` degrees about +z (0 for NaN: orientation unknown)."""
    if not math.isfinite(deg):
        deg = 0.0
    h = math.radians(deg) / 2
    return 0.0, 0.0, math.sin(h), math.cos(h)


class McapRecorder:
    """Record a run of ``machine`` to the MCAP file ``path``; see the module docstring.

    ``kind``: ``pick``, ``track`` or ``camera`` (which machine, for the replay); ``arm``: its
    ``hal.Arm`` (poses; None: no tool frame); ``table``: the table calibration (metadata, the
    camera's pose and intrinsics, tags and bricks located); ``intrinsics``: (K 3 x 3 px,
    distortion, ROS model name) when the table has none (the track camera's); ``metadata``:
    more key/values for the ``armsm`` record (values made strings; dicts and lists as JSON);
    ``image_format``: ``jpeg``, ``png`` or ``raw``; ``image_fps``, ``pose_fps``: at most this
    many images (beyond those the vision ran on) and poses per second of the machine's
    clock."""

    def __init__(self, path: str | os.PathLike, machine: Any, *, kind: str, arm: Any = None,
                 table: Any = None, intrinsics: tuple[Any, Any, str] | None = None,
                 metadata: dict[str, Any] | None = None, image_format: str = "jpeg",
                 jpeg_quality: int = 95, image_fps: float = 10.0,
                 pose_fps: float = 10.0) -> None:
        from mcap_protobuf.writer import Writer

        if image_format not in IMAGE_FORMATS:
            raise ValueError(f"image format must be one of {', '.join(IMAGE_FORMATS)}, "
                             f"not {image_format!r}")
        for name, v in (("image_fps", image_fps), ("pose_fps", pose_fps)):
            if not (v > 0 and math.isfinite(v)):
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
        self.path = Path(path)
        self.part = self.path.with_name(self.path.name + ".part")
        self.kind, self.arm, self.table = kind, arm, table
        self.image_format, self.jpeg_quality = image_format, int(jpeg_quality)
        self.image_period, self.pose_period = 1.0 / image_fps, 1.0 / pose_fps
        self.intrinsics = intrinsics
        cam = getattr(table, "camera", None)
        if intrinsics is None and cam is not None:
            self.intrinsics = (cam.camera_matrix, cam.distortion, cam.distortion_model)
        #: counts of what was written: steps seen, images, depth images, transforms, logs
        self.counts = {"steps": 0, "images": 0, "depth": 0, "annotations": 0, "transforms": 0,
                       "logs": 0, "calibrations": 0}
        self._last_image_t = -math.inf
        self._last_pose_t = -math.inf
        self._last_result: Any = getattr(machine, "result", None) or getattr(
            getattr(machine, "perception", None), "last_result", None)
        self._closed = False
        self._fh = open(self.part, "wb")  # noqa: SIM115 - closed in close()
        try:
            self.writer = Writer(self._fh)
            self.writer.add_metadata(METADATA_NAME, self._metadata(machine, metadata or {}))
        except BaseException:
            self._fh.close()
            self.part.unlink(missing_ok=True)
            raise
        machine.on_transition(self.on_event)
        machine.on_decision(self.on_event)

    # -- metadata ------------------------------------------------------------------------------
    def _metadata(self, machine: Any, extra: dict[str, Any]) -> dict[str, str]:
        from armsm.run import is_virtual

        doc: dict[str, Any] = {
            "machine": self.kind, "armsm_version": armsm_version(),
            "machine_class": type(machine).__name__,
            "clock": "virtual" if is_virtual(machine.clock) else "wall",
            "start_time_s": machine.clock.now(),
            "image_format": self.image_format, "length_unit": "m (armsm mm / 1000)",
        }
        if self.table is not None:
            doc["table"] = self.table.to_dict()
        if self.intrinsics is not None:
            k, d, model = self.intrinsics
            doc["camera"] = {"camera_matrix": np.asarray(k, float).tolist(),
                             "distortion": np.asarray(d, float).ravel().tolist(),
                             "distortion_model": model}
        if self.arm is not None:
            doc["arm_model"] = getattr(self.arm, "model", type(self.arm).__name__)
            try:
                doc["arm_start_joints"] = [float(v) for v in self.arm.joints()]
            except (HalError, NotImplementedError):
                pass
        doc.update(extra)
        return {k: v if isinstance(v, str) else json.dumps(v) for k, v in doc.items()
                if v is not None}

    # -- the hooks -----------------------------------------------------------------------------
    def on_event(self, ev: Any) -> None:
        """A transition or decision (``armsm.core.Event``) as a ``foxglove.Log``."""
        from foxglove_schemas_protobuf.Log_pb2 import Log

        if self._closed:
            return
        if ev.kind == "transition":
            text = f"{ev.src} -> {ev.dst} ({ev.trigger}{': ' + ev.reason if ev.reason else ''})"
            level = Log.ERROR if ev.dst == "fault" else \
                Log.WARNING if ev.dst == "stopped" else Log.INFO
        else:
            text = f"decided {ev.trigger}: {ev.reason}"
            level = Log.WARNING if ev.trigger in WARNING_DECISIONS else Log.INFO
        msg = Log(level=level, message=text, name=f"{self.kind}.{ev.kind}")
        stamp(msg.timestamp, ev.t)
        self._write(LOG_TOPIC, msg, ev.t)
        self.counts["logs"] += 1

    def on_step(self, machine: Any, frame: Any) -> None:
        """The run loop's hook: after each step, the frame (when due), its annotations and
        intrinsics, and the poses (when due)."""
        if self._closed:
            return
        t = float(machine.now)
        self.counts["steps"] += 1
        result = self._new_result(machine)
        located: list = []
        if _is_image(frame) and (result is not None
                                  or t - self._last_image_t >= self.image_period - 1e-9):
            located = self._write_frame(machine, frame, t, result)
            self._last_image_t = t
        if located or t - self._last_pose_t >= self.pose_period - 1e-9:
            self._write_transforms(machine, t, located)

    def _new_result(self, machine: Any) -> Any:
        """The machine's vision result if its vision ran on this step's frame, else None."""
        res = getattr(machine, "result", None)
        if res is None:
            res = getattr(getattr(machine, "perception", None), "last_result", None)
        if res is None or res is self._last_result:
            return None
        self._last_result = res
        return res

    # -- frames --------------------------------------------------------------------------------
    def _write(self, topic: str, msg: Any, t: float, sequence: int = 0) -> None:
        ns = seconds_to_ns(t)
        self.writer.write_message(topic, msg, log_time=ns, publish_time=ns, sequence=sequence)

    def _write_frame(self, machine: Any, frame: Any, t: float, result: Any) -> list:
        """The frame, its depth, intrinsics and annotations; returns the tags located in it
        (``calib.locate.Located``) for the transforms."""
        ts = float(frame.timestamp)
        seq = int(frame.index) & 0xFFFFFFFF
        depth = getattr(frame, "depth", None)
        if depth is not None:
            self._write(DEPTH_TOPIC, encode_depth(depth, ts, CAMERA_FRAME), t, seq)
            self.counts["depth"] += 1
        img = frame.image
        self._write(IMAGE_TOPIC, encode_image(img, ts, image_format=self.image_format,
                                              jpeg_quality=self.jpeg_quality,
                                              frame_id=CAMERA_FRAME), t, seq)
        self.counts["images"] += 1
        if self.intrinsics is not None:
            self._write(CALIBRATION_TOPIC, self._calibration(img, ts), t, seq)
            self.counts["calibrations"] += 1
        annotations, located = self._annotations(machine, frame, ts, result)
        self._write(ANNOTATIONS_TOPIC, annotations, t, seq)
        self.counts["annotations"] += 1
        return located

    def _calibration(self, img: np.ndarray, ts: float) -> Any:
        from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration

        k, d, model = self.intrinsics
        k = np.asarray(k, float)
        p = np.hstack([k, np.zeros((3, 1))])
        msg = CameraCalibration(frame_id=CAMERA_FRAME, width=img.shape[1], height=img.shape[0],
                                distortion_model=model, D=np.asarray(d, float).ravel().tolist(),
                                K=k.ravel().tolist(), R=np.eye(3).ravel().tolist(),
                                P=p.ravel().tolist())
        stamp(msg.timestamp, ts)
        return msg

    def _annotations(self, machine: Any, frame: Any, ts: float, result: Any) -> tuple[Any, list]:
        from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations

        out = ImageAnnotations()
        located: list = []
        if result is None:
            return out, located
        green, yellow, white = (0.1, 0.9, 0.2, 1.0), (1.0, 0.85, 0.1, 1.0), (1.0, 1.0, 1.0, 1.0)
        for d in result.detections:
            self._polygon(out, d.corners, green, ts)
            self._text(out, d.center, f"{d.id}", green, ts)
        for tr in result.tracks:
            self._circle(out, tr.center, 10.0, yellow, ts)
        perception = getattr(machine, "perception", None)
        table = getattr(perception, "table", None)
        if perception is not None and table is not None:
            located = self._bricks_and_tags(out, perception, table, frame, result, ts)
        error = getattr(machine, "error_px", None)
        centre = getattr(getattr(machine, "config", None), "image_centre_px", None)
        if error is not None and centre is not None:
            from foxglove_schemas_protobuf.PointsAnnotation_pb2 import PointsAnnotation

            self._polygon(out, [centre, (centre[0] + error[0], centre[1] + error[1])], white,
                          ts, PointsAnnotation.LINE_STRIP)
        loc = getattr(machine, "tag_location", None)
        if loc is not None and getattr(machine, "track", None) is not None:
            located = [("tag", getattr(machine, "target_id", None), loc.arm_mm, math.nan)]
        return out, located

    def _bricks_and_tags(self, out: Any, perception: Any, table: Any, frame: Any, result: Any,
                         ts: float) -> list:
        """Bricks found as the machine finds them (only on frames its vision ran on) and the
        tracked tags located with the table calibration."""
        from calib.locate import locate_tracks
        from vision.bricks import detect_bricks, tag_exclusions

        colours = {"red": (1.0, 0.2, 0.2, 1.0), "white": (1.0, 1.0, 1.0, 1.0),
                   "black": (0.3, 0.3, 0.3, 1.0), "green": (0.2, 1.0, 0.2, 1.0),
                   "blue": (0.3, 0.5, 1.0, 1.0), "yellow": (1.0, 0.9, 0.1, 1.0)}
        for b in detect_bricks(frame.image, perception.bricks_config,
                               tag_exclusions(result.detections)):
            c = colours.get(b.color, (1.0, 0.0, 1.0, 1.0))
            self._polygon(out, np.asarray(b.box, float).tolist(), c, ts)
            self._circle(out, b.center, 6.0, c, ts)
            self._text(out, b.center, b.color, c, ts)
        corners = {d.id: d.corners for d in result.detections}
        tracks = [_Centre(tr.tag_id, tr.center) for tr in result.tracks if tr.tag_id in corners]
        try:
            tags = locate_tracks(table, tracks, corners)
        except ValueError:  # a pixel whose ray misses the table: nothing located
            return []
        return [("tag", o.id, (o.x_mm, o.y_mm, o.z_mm), o.yaw_deg) for o in tags]

    @staticmethod
    def _point(xy: Any) -> Any:
        from foxglove_schemas_protobuf.Point2_pb2 import Point2

        return Point2(x=float(xy[0]) + 0.5, y=float(xy[1]) + 0.5)  # pixel centre -> corner

    @staticmethod
    def _color(c: tuple) -> Any:
        from foxglove_schemas_protobuf.Color_pb2 import Color

        return Color(r=c[0], g=c[1], b=c[2], a=c[3])

    def _polygon(self, out: Any, pts: Any, c: tuple, ts: float, kind: Any = None) -> None:
        from foxglove_schemas_protobuf.PointsAnnotation_pb2 import PointsAnnotation

        a = out.points.add()
        a.type = PointsAnnotation.LINE_LOOP if kind is None else kind
        a.points.extend(self._point(p) for p in pts)
        a.outline_color.CopyFrom(self._color(c))
        a.thickness = 2.0
        stamp(a.timestamp, ts)

    def _circle(self, out: Any, xy: Any, diameter: float, c: tuple, ts: float) -> None:
        a = out.circles.add()
        a.position.CopyFrom(self._point(xy))
        a.diameter, a.thickness = diameter, 2.0
        a.outline_color.CopyFrom(self._color(c))
        stamp(a.timestamp, ts)

    def _text(self, out: Any, xy: Any, text: str, c: tuple, ts: float) -> None:
        a = out.texts.add()
        a.position.CopyFrom(self._point(xy))
        a.text, a.font_size = text, 14.0
        a.text_color.CopyFrom(self._color(c))
        a.background_color.CopyFrom(self._color((0.0, 0.0, 0.0, 0.6)))
        stamp(a.timestamp, ts)

    # -- poses ---------------------------------------------------------------------------------
    def frames(self, machine: Any, located: list) -> list[tuple[str, tuple, tuple]]:
        """(child frame, translation mm, quaternion x y z w) of every frame below ``arm``
        known now: the tool (from the arm), the camera, the ``located`` tags."""
        out: list[tuple[str, tuple, tuple]] = []
        table = self.table
        if table is not None and getattr(table, "R_wc", None) is not None:
            out.append((CAMERA_FRAME, tuple(np.asarray(table.t_wc, float)),
                        quaternion_from_matrix(table.R_wc)))
        wrist = getattr(machine, "wrist_camera", None)
        if self.arm is not None:
            try:
                if wrist is not None:  # the DOFBOT: joints -> FK and the wrist camera
                    q = tuple(float(v) for v in self.arm.joints())
                    tool = machine.kin.forward(q)
                    out.append((TOOL_FRAME, (tool.x, tool.y, tool.z), yaw_quaternion(tool.yaw)))
                    r, o = wrist.pose(q)
                    out.append((CAMERA_FRAME, tuple(o), quaternion_from_matrix(r)))
                else:
                    p = self.arm.pose()
                    out.append((TOOL_FRAME, (p.x, p.y, p.z), yaw_quaternion(p.r)))
            except HalError:
                pass  # an arm that does not answer now: no pose this time
        for _, tag_id, xyz, yaw in located:
            if tag_id is not None:
                out.append((f"tag_{tag_id}", tuple(xyz), yaw_quaternion(yaw)))
        return out

    def _write_transforms(self, machine: Any, t: float, located: list) -> None:
        from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms

        msg = FrameTransforms()
        for child, xyz, q in self.frames(machine, located):
            tf = msg.transforms.add()
            stamp(tf.timestamp, t)
            tf.parent_frame_id, tf.child_frame_id = ROOT_FRAME, child
            tf.translation.x, tf.translation.y, tf.translation.z = (float(v) / 1000.0
                                                                    for v in xyz)
            tf.rotation.x, tf.rotation.y, tf.rotation.z, tf.rotation.w = q
        if msg.transforms:
            self._write(TF_TOPIC, msg, t)
            self.counts["transforms"] += 1
        self._last_pose_t = t

    # -- the end -------------------------------------------------------------------------------
    def close(self, result: Any = None) -> None:
        """Write ``armsm.result`` (the counts, and the ``armsm.run.RunResult`` when given), the
        summary, and rename ``PATH.part`` to ``PATH``. Safe to call twice."""
        if self._closed:
            return
        self._closed = True
        try:
            doc = {k: str(v) for k, v in self.counts.items()}
            if result is not None:
                doc["result"] = json.dumps(result.as_dict())
            self.writer.add_metadata(METADATA_NAME + ".result", doc)
            self.writer.finish()
            self._fh.flush()
            os.fsync(self._fh.fileno())
        finally:
            self._fh.close()
        os.replace(self.part, self.path)

    def __enter__(self) -> McapRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# ---------------------------------------------------------------------------------------------
# Reading a recorded run back (``armsm replay``)
# ---------------------------------------------------------------------------------------------
_TRANSITION = re.compile(r"^(\S+) -> (\S+) \(([^:)]+)(?:: (.*))?\)$", re.S)


@dataclass
class RecordedRun:
    """What a replay needs of a recording: its ``armsm`` metadata (``metadata``: key -> string;
    ``value(key)`` decodes JSON), its ``armsm.result`` record (``result``; empty for a file
    whose recording was killed), and its ``foxglove.Log`` messages as ``(t s, name,
    message)``; ``end_s``: the latest log time (s)."""

    path: str
    metadata: dict[str, str]
    result: dict[str, str]
    logs: list[tuple[float, str, str]] = field(default_factory=list)
    end_s: float = 0.0

    @property
    def machine(self) -> str:
        return self.metadata.get("machine", "")

    def value(self, key: str, default: Any = None) -> Any:
        """The metadata ``key`` decoded from JSON (a plain string as it is)."""
        text = self.metadata.get(key)
        if text is None:
            return default
        try:
            return json.loads(text)
        except ValueError:
            return text

    def recorded_result(self) -> dict[str, Any]:
        """The recorded run's ``RunResult.as_dict()`` ({} when the recording did not end)."""
        try:
            return json.loads(self.result.get("result", "{}"))
        except ValueError:
            return {}

    def transitions(self) -> list[tuple[float, str, str, str, str]]:
        """``(t, src, dst, trigger, reason)`` of every logged transition, oldest first."""
        out = []
        for t, name, text in self.logs:
            m = _TRANSITION.match(text) if name.endswith(".transition") else None
            if m:
                out.append((t, m[1], m[2], m[3], m[4] or ""))
        return out

    def semaphore(self) -> list[tuple[float, str]]:
        """``(t, colour)`` of the semaphore changes the recorded pick machine acted on: green
        (a ``green`` transition, a resume from ``paused``) and red (a ``red`` transition, a
        pause requested while executing)."""
        out = []
        for t, src, _, trigger, reason in self.transitions():
            if trigger in ("green", "red"):
                out.append((t, trigger))
            elif src == "paused" and reason.startswith("resume"):
                out.append((t, "green"))
        out += [(t, "red") for t, name, text in self.logs
                if name.endswith(".decision") and text.startswith("decided pause-requested")]
        return sorted(out, key=lambda e: e[0])


def read_run(path: str | os.PathLike) -> RecordedRun:
    """The ``RecordedRun`` of an MCAP file written by ``McapRecorder`` (also one whose
    recording was killed: ``PATH.part``); ``ValueError`` (one line) for a file that is not
    one."""
    from foxglove_schemas_protobuf.Log_pb2 import Log

    from hal.camera import CameraError
    from hal.mcapcam import stream_records

    meta: dict[str, dict[str, str]] = {}
    logs, end = [], 0
    try:
        with open(path, "rb") as fh:
            for _, topic, message in stream_records(fh, None, meta):
                end = max(end, message.log_time)
                if topic == LOG_TOPIC:
                    log = Log.FromString(message.data)
                    logs.append((message.log_time * 1e-9, log.name, log.message))
    except FileNotFoundError:
        raise ValueError(f"{path}: no such file") from None
    except CameraError as exc:
        raise ValueError(f"{path}: {exc}") from None
    if METADATA_NAME not in meta:
        raise ValueError(f"{path}: not an armsm recording (no {METADATA_NAME!r} metadata)")
    logs.sort(key=lambda e: e[0])
    return RecordedRun(str(path), meta[METADATA_NAME], meta.get(METADATA_NAME + ".result", {}),
                       logs, end * 1e-9)


class ScriptedSemaphore:
    """A camera for the run loop that, before handing out each frame, gives ``machine`` the
    semaphore changes (``RecordedRun.semaphore()``) whose time has come on its clock: the
    recorded run's semaphore, replayed. Everything else is ``camera``'s."""

    def __init__(self, camera: Any, machine: Any, events: list[tuple[float, str]]) -> None:
        self.camera, self.machine = camera, machine
        self.events = list(events)

    def read(self) -> Any:
        frame = self.camera.read()
        now = self.machine.clock.now()
        while self.events and self.events[0][0] <= now + 1e-6:
            self.machine.semaphore(self.events.pop(0)[1])
        return frame

    def close(self) -> None:
        self.camera.close()


def _is_image(frame: Any) -> bool:
    """A camera frame (not None, nor an ``Observation`` from the bus), without touching its
    ``image``: the simulators render a frame's image when it is first read."""
    from armsm.perceive import Observation

    return frame is not None and not isinstance(frame, Observation)


class _Centre:
    """What ``calib.locate.locate_tracks`` reads of a track: ``id`` and ``center`` (px)."""

    def __init__(self, tag_id: int, center: tuple[float, float]) -> None:
        self.id, self.center = tag_id, center

"""``mcap://PATH``: the camera frames of a run recorded as MCAP (``armsm pick|track|camera
--record run.mcap``, ``armsm.record_mcap``) played back as a camera, and the MCAP layout both
sides share: topic names and the frame <-> Foxglove message codec.

The file uses Foxglove's published protobuf schemas (``foxglove-schemas-protobuf``), so it opens
in Foxglove as it is:

=========================== ============================ =====================================
topic                       schema                       what
=========================== ============================ =====================================
``/camera/image``           ``foxglove.CompressedImage`` colour frames (``jpeg`` or ``png``), or
                            (or ``foxglove.RawImage``)   raw ``bgr8`` / ``mono8``
``/camera/depth``           ``foxglove.RawImage``        depth, ``16UC1``, millimetres (REP 118)
``/camera/calibration``     ``foxglove.CameraCalibration`` intrinsics, when known
``/camera/annotations``     ``foxglove.ImageAnnotations`` tags, tracks, bricks on the image
``/tf``                     ``foxglove.FrameTransforms`` arm, tool, camera and tag frames (m)
``/log``                    ``foxglove.Log``             transitions, decisions, faults
=========================== ============================ =====================================

plus one MCAP metadata record named ``armsm`` (``METADATA_NAME``: which machine, the armsm
version, and what a replay needs). Every message's log time is the recording machine's clock in
nanoseconds (virtual on the simulators); an image's ``timestamp`` is the frame's exposure on the
camera's clock. The depth of a frame is written just before its colour image, with the same log
time and the same ``sequence`` (the frame's index).

Playing back (``McapCamera``): frames in log-time order with their recorded timestamps, indices
and depth; ``truth`` is None. ``speed=max`` (default) hands them out as fast as they are read;
``speed=recorded`` waits on ``clock`` between them as they were recorded. A virtual ``clock``
(``hal.clock.ManualClock``, e.g. a ``fake://`` arm's) is moved forward to each frame's log time
as it is read, so a machine stepping on it sees the times it saw when the run was recorded.
With ``sync`` (what ``armsm replay`` uses) the camera follows that virtual clock instead, as a
live camera would: the first read jumps the clock to the first frame, and after that a frame is
handed out once the clock has reached its log time, ``None`` before (and after the last one:
``ended``), so a run loop that advances the clock one frame period per step steps at the
recorded times, between frames too. Only the frames that were recorded come back (the recorder
may have kept fewer than every frame, see ``armsm.record_mcap``). A file without its summary
(the recording process was killed) is still read, from the start.
"""

from __future__ import annotations

import math
import os
import struct
from pathlib import Path
from typing import Any

import numpy as np

from hal.camera import Camera, CameraError, CameraFrame
from hal.clock import Clock, ManualClock, SystemClock
from hal.errors import UriError
from hal.uri import DeviceUri

IMAGE_TOPIC = "/camera/image"
DEPTH_TOPIC = "/camera/depth"
CALIBRATION_TOPIC = "/camera/calibration"
ANNOTATIONS_TOPIC = "/camera/annotations"
TF_TOPIC = "/tf"
LOG_TOPIC = "/log"
#: the name of the MCAP metadata record the recorder writes
METADATA_NAME = "armsm"
#: the colour image encodings: CompressedImage formats, or ``raw`` (RawImage, lossless)
IMAGE_FORMATS = ("jpeg", "png", "raw")


def stamp(message_timestamp: Any, seconds: float) -> None:
    """Set a ``google.protobuf.Timestamp`` field to ``seconds`` (>= 0; clamped)."""
    ns = seconds_to_ns(seconds)
    message_timestamp.seconds, message_timestamp.nanos = divmod(ns, 1_000_000_000)


def seconds_to_ns(seconds: float) -> int:
    """Clock seconds as MCAP nanoseconds (>= 0: MCAP times are unsigned)."""
    return max(0, int(round(float(seconds) * 1e9))) if math.isfinite(seconds) else 0


def encode_image(image: np.ndarray, timestamp: float, *, image_format: str = "jpeg",
                 jpeg_quality: int = 95, frame_id: str = "camera") -> Any:
    """A colour (BGR) or grey uint8 ``image`` as a Foxglove message: ``CompressedImage``
    (``jpeg``, ``png``) or ``RawImage`` (``raw``: ``bgr8`` / ``mono8``)."""
    import cv2

    if image_format not in IMAGE_FORMATS:
        raise ValueError(f"image format must be one of {', '.join(IMAGE_FORMATS)}, "
                         f"not {image_format!r}")
    img = np.ascontiguousarray(image)
    if image_format == "raw":
        from foxglove_schemas_protobuf.RawImage_pb2 import RawImage

        msg = RawImage(frame_id=frame_id, width=img.shape[1], height=img.shape[0],
                       encoding="mono8" if img.ndim == 2 else "bgr8",
                       step=img.shape[1] * (1 if img.ndim == 2 else 3), data=img.tobytes())
    else:
        from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

        params = [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)] if image_format == "jpeg" else \
            [cv2.IMWRITE_PNG_COMPRESSION, 1]
        ok, buf = cv2.imencode(".jpg" if image_format == "jpeg" else ".png", img, params)
        if not ok:
            raise CameraError(f"cannot encode a {img.shape} image as {image_format}")
        msg = CompressedImage(frame_id=frame_id, format=image_format, data=buf.tobytes())
    stamp(msg.timestamp, timestamp)
    return msg


def encode_depth(depth: np.ndarray, timestamp: float, frame_id: str = "camera") -> Any:
    """A 16-bit depth image (mm, 0 = no measurement) as a ``RawImage`` ``16UC1``
    (little-endian)."""
    from foxglove_schemas_protobuf.RawImage_pb2 import RawImage

    d = np.ascontiguousarray(depth, dtype="<u2")
    msg = RawImage(frame_id=frame_id, width=d.shape[1], height=d.shape[0], encoding="16UC1",
                   step=d.shape[1] * 2, data=d.tobytes())
    stamp(msg.timestamp, timestamp)
    return msg


def decode_image(schema_name: str, data: bytes) -> tuple[np.ndarray, float]:
    """(image, timestamp s) of a serialised ``foxglove.CompressedImage`` or
    ``foxglove.RawImage`` (``bgr8``, ``rgb8``, ``mono8``, ``16UC1``/``mono16``)."""
    if schema_name == "foxglove.CompressedImage":
        import cv2
        from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

        msg = CompressedImage.FromString(data)
        img = cv2.imdecode(np.frombuffer(msg.data, np.uint8), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise CameraError(f"an undecodable {msg.format!r} image")
    elif schema_name == "foxglove.RawImage":
        from foxglove_schemas_protobuf.RawImage_pb2 import RawImage

        msg = RawImage.FromString(data)
        img = _raw(msg)
    else:
        raise CameraError(f"not an image message: {schema_name}")
    return img, msg.timestamp.seconds + msg.timestamp.nanos * 1e-9


def _raw(msg: Any) -> np.ndarray:
    layouts = {"bgr8": ("u1", 3), "rgb8": ("u1", 3), "mono8": ("u1", 1), "16UC1": ("<u2", 1),
               "mono16": ("<u2", 1)}
    if msg.encoding not in layouts:
        raise CameraError(f"raw image encoding {msg.encoding!r} is not one of "
                          f"{', '.join(layouts)}")
    dtype, ch = layouts[msg.encoding]
    row = msg.width * ch * np.dtype(dtype).itemsize
    buf = np.frombuffer(msg.data, np.uint8)
    if msg.step < row or buf.size < msg.step * msg.height:
        raise CameraError(f"raw image {msg.width}x{msg.height} {msg.encoding}: "
                          f"{buf.size} bytes with step {msg.step}")
    rows = buf[:msg.step * msg.height].reshape(msg.height, msg.step)[:, :row]
    img = np.ascontiguousarray(rows).view(dtype).reshape(
        (msg.height, msg.width) if ch == 1 else (msg.height, msg.width, ch))
    if msg.encoding == "rgb8":
        img = np.ascontiguousarray(img[:, :, ::-1])
    return img.astype(np.uint16) if dtype == "<u2" else img


#: what the mcap readers raise on a file that is not MCAP, or is cut short
READ_ERRORS: tuple[type[BaseException], ...] = (ValueError, EOFError, KeyError, struct.error)


def stream_records(fh: Any, topics: tuple[str, ...] | None = None,
                   metadata: dict[str, dict[str, str]] | None = None) -> Any:
    """``(schema name, topic, mcap.records.Message)`` of the MCAP stream ``fh`` in file order
    (every topic, or ``topics``), collecting its metadata records into ``metadata`` on the
    way; a stream cut short (a recording killed) ends where its last whole record does.
    Raises ``CameraError`` for a stream that is not MCAP at all."""
    from mcap.exceptions import McapError
    from mcap.records import Channel, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader

    schemas: dict[int, str] = {}
    chans: dict[int, tuple[str, int]] = {}
    records = StreamReader(fh, record_size_limit=1 << 30).records
    n = 0
    while True:
        try:
            r = next(records, None)
        except (McapError, *READ_ERRORS) as exc:
            if n == 0:
                raise CameraError(f"not a readable MCAP file ({exc})") from None
            return  # cut short: what was read is all there is
        if r is None:
            return
        n += 1
        if isinstance(r, Schema):
            schemas[r.id] = r.name
        elif isinstance(r, Channel):
            chans[r.id] = (r.topic, r.schema_id)
        elif isinstance(r, Metadata) and metadata is not None:
            metadata[r.name] = dict(r.metadata)
        elif isinstance(r, Message) and r.channel_id in chans:
            topic, schema_id = chans[r.channel_id]
            if topics is None or topic in topics:
                yield schemas.get(schema_id, ""), topic, r


def has_summary(fh: Any) -> bool:
    """Whether the MCAP stream ``fh`` ends with its summary (the writer was closed); leaves the
    stream at its start."""
    from mcap.exceptions import McapError
    from mcap.reader import SeekingReader

    try:
        return SeekingReader(fh).get_summary() is not None
    except (McapError, *READ_ERRORS):
        return False
    finally:
        fh.seek(0)


def read_metadata(path: str | os.PathLike) -> dict[str, dict[str, str]]:
    """Every metadata record of the MCAP file ``path``: name -> key/value strings."""
    out: dict[str, dict[str, str]] = {}
    with open(path, "rb") as fh:
        try:
            for _ in stream_records(fh, (), out):
                pass
        except CameraError as exc:
            raise CameraError(f"{path}: {exc}") from None
    return out


class McapCamera(Camera):
    """The colour (and depth) frames of an MCAP recording; see the module docstring.
    ``realtime``: wait on ``clock`` between frames as recorded (``speed=recorded``); ``sync``:
    follow a virtual ``clock`` (None until it reaches the next frame's log time)."""

    #: a frame whose log time is within this of the clock is due (s; float sums of periods)
    SYNC_TOLERANCE_S = 1e-6

    def __init__(self, path: str | os.PathLike, *, realtime: bool = False,
                 clock: Clock | None = None, sync: bool = False) -> None:
        from mcap.exceptions import McapError
        from mcap.reader import SeekingReader

        self.path = Path(path)
        if not self.path.is_file():
            raise CameraError(f"recording {str(self.path)!r} is not a file")
        self.realtime = realtime
        if sync and not isinstance(clock, ManualClock):
            raise CameraError("mcap: sync needs a virtual clock (hal.clock.ManualClock)")
        self.sync = sync
        #: True once the last frame has been handed out
        self.ended = False
        #: the clock frames are paced on (``realtime``) and that a virtual one is moved along
        self.clock: Clock = clock or SystemClock()
        self._fh = open(self.path, "rb")  # noqa: SIM115 - closed in close()
        try:
            if has_summary(self._fh):  # in log-time order, through the index
                items = SeekingReader(self._fh).iter_messages(
                    topics=[IMAGE_TOPIC, DEPTH_TOPIC], log_time_order=True)
                self._messages = ((s.name, c.topic, m) for s, c, m in items)
            else:  # no summary (its recording was killed): in file order
                self._messages = stream_records(self._fh, (IMAGE_TOPIC, DEPTH_TOPIC))
            self._first = self._next()
        except (McapError, *READ_ERRORS) as exc:
            self._fh.close()
            raise CameraError(f"{self.path}: not a readable MCAP file ({exc})") from None
        except CameraError as exc:
            self._fh.close()
            raise CameraError(f"{self.path}: {exc}") from None
        except BaseException:
            self._fh.close()
            raise
        self._depth: dict[int, np.ndarray] = {}
        self._t0: float | None = None  # (clock now - recorded log time) of the first frame
        self.frames = 0  #: frames handed out

    def _next(self) -> Any:
        return next(self._messages, None)

    def read(self) -> CameraFrame | None:
        from mcap.exceptions import McapError

        try:
            return self._read()
        except (McapError, *READ_ERRORS) as exc:
            # a recording cut short (its process killed): what was read is all there is
            self._first = None
            if self.frames == 0:
                raise CameraError(f"{self.path}: unreadable MCAP data ({exc})") from None
            return None

    def _read(self) -> CameraFrame | None:
        while True:
            if self._first is None:
                self._first = self._next()
            item = self._first
            if item is None:
                self.ended = True
                return None
            schema, topic, message = item
            if (self.sync and self.frames and topic == IMAGE_TOPIC
                    and message.log_time * 1e-9 > self.clock.now() + self.SYNC_TOLERANCE_S):
                return None  # not yet: the clock has not reached this frame
            self._first = None
            if topic == DEPTH_TOPIC:
                depth, _ = decode_image(schema, message.data)
                self._depth = {message.sequence: depth}  # the next image's (written before it)
                continue
            image, timestamp = decode_image(schema, message.data)
            depth = self._depth.pop(message.sequence, None)
            self._depth = {}
            self._pace(message.log_time * 1e-9)
            self.frames += 1
            return CameraFrame(image, timestamp, int(message.sequence), depth)

    def _pace(self, t_rec: float) -> None:
        clock = self.clock
        if isinstance(clock, ManualClock):
            if t_rec > clock.now():
                clock.advance(t_rec - clock.now())
            return
        if self.realtime:
            if self._t0 is None:
                self._t0 = clock.now() - t_rec
            clock.sleep(self._t0 + t_rec - clock.now())

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.close()


def open_mcap(uri: DeviceUri, clock: Clock | None = None) -> McapCamera:
    """``mcap://PATH?speed=max|recorded`` (PATH relative or absolute)."""
    opts = uri.options_as({"speed": str})
    speed = opts.get("speed", "max")
    if speed not in ("max", "recorded"):
        raise UriError(f"{uri.raw}: speed must be 'max' or 'recorded'")
    if not uri.target:
        raise UriError(f"{uri.raw}: no file given (mcap://path/to/run.mcap)")
    return McapCamera(uri.target, realtime=speed == "recorded", clock=clock)

"""One camera frame of a trial file as a JPEG, whichever codec recorded it.

- `/camera/image` (`--camera-codec jpeg`): the stored JPEG nearest the time.
- `/camera/video` (`--camera-codec h264`): the access units from the keyframe
  at or before the nearest frame up to it are kept during one pass over the
  file (at most a second of video, the keyframe interval), then decoded in
  order with PyAV and the last picture encoded as a JPEG.

One pass, memory bounded by one keyframe interval.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from recorder import contract
from recorder.mcapscan import Scan, scan_file
from recorder.video import is_keyframe

JPEG_QUALITY = 90


class _Nearest:
    """The frame nearest `target` (publish ns) while the file streams past, and its GOP."""

    def __init__(self, target: int) -> None:
        self.target = target
        self.best = math.inf
        self.jpeg: bytes | None = None
        self.gop: list[bytes] = []  # H.264 since the last keyframe (decodable from its start)
        self.best_gop: list[bytes] | None = None

    def image(self, pub_ns: int, data: bytes) -> None:
        from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

        d = abs(pub_ns - self.target)
        if d < self.best:
            msg = CompressedImage()
            msg.ParseFromString(data)
            self.best, self.jpeg, self.best_gop = d, bytes(msg.data) or None, None

    def video(self, pub_ns: int, data: bytes) -> None:
        from foxglove_schemas_protobuf.CompressedVideo_pb2 import CompressedVideo

        msg = CompressedVideo()
        msg.ParseFromString(data)
        sample = bytes(msg.data)
        if is_keyframe(sample):
            self.gop = []
        elif not self.gop:
            return  # no keyframe yet: not decodable
        self.gop.append(sample)
        d = abs(pub_ns - self.target)
        if d < self.best:
            self.best, self.best_gop, self.jpeg = d, list(self.gop), None


def decode_last(samples: list[bytes]) -> Any:
    """Decode H.264 access units in order (the first a keyframe); the last picture, BGR."""
    import av

    cc = av.CodecContext.create("h264", "r")
    last = None
    for s in samples:
        for fr in cc.decode(av.Packet(s)):
            last = fr
    for fr in cc.decode(None):
        last = fr
    return None if last is None else last.to_ndarray(format="bgr24")


def to_jpeg(image: Any, quality: int = JPEG_QUALITY) -> bytes | None:
    import cv2

    ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, quality])
    return buf.tobytes() if ok else None


def frame_near(p: Path, target_ns: int) -> bytes | None:
    """The JPEG of the camera frame nearest publish time `target_ns`, or None (no camera)."""
    near = _Nearest(target_ns)
    scan = Scan()

    def sink(cid: int, _log: int, pub_ns: int, data: memoryview) -> None:
        ch = scan.channels.get(cid)
        if ch is None:
            return
        if ch.topic == contract.CAMERA_VIDEO_TOPIC:
            near.video(pub_ns, bytes(data))
        else:
            near.image(pub_ns, bytes(data))

    scan_file(str(p), want=lambda topic: topic in contract.CAMERA_TOPICS, sink=sink, scan=scan)
    if near.jpeg is not None:
        return near.jpeg
    if not near.best_gop:
        return None
    image = decode_last(near.best_gop)
    return None if image is None else to_jpeg(image)


class LiveVideo:
    """The pictures of a growing `/camera/video` stream, decoded as the access units come.

    One H.264 decoder per live stream is fed each access unit once, in order, and
    only when a picture is wanted (`feed` keeps the units since the last wanted
    picture; a keyframe drops the undecoded ones before it, which it does not
    need). So a stream costs at most one decode per recorded frame, and a first
    look at a long file decodes from its last keyframe only.
    """

    def __init__(self) -> None:
        self._cc: Any = None
        self._pending: list[bytes] = []
        self._keyed = False  # a keyframe has been seen: what follows is decodable

    def feed(self, data: bytes) -> bool:
        """Take one `foxglove.CompressedVideo` message; False if it cannot be decoded yet."""
        from foxglove_schemas_protobuf.CompressedVideo_pb2 import CompressedVideo

        msg = CompressedVideo()
        msg.ParseFromString(data)
        sample = bytes(msg.data)
        if not sample:
            return False
        if is_keyframe(sample):
            self._pending = []  # not needed: decoding restarts at this keyframe
            self._keyed = True
        elif not self._keyed:
            return False  # no keyframe yet: not decodable
        self._pending.append(sample)
        return True

    def picture(self) -> bytes | None:
        """The newest picture fed so far as a JPEG (None: nothing decodable)."""
        import av

        if not self._pending:
            return None
        if self._cc is None:
            self._cc = av.CodecContext.create("h264", "r")
            self._cc.thread_count = 1  # a picture out for each unit in (no frame threads)
        last = None
        pending, self._pending = self._pending, []
        for s in pending:
            try:
                for fr in self._cc.decode(av.Packet(s)):
                    last = fr
            except av.error.InvalidDataError:  # a damaged unit: the next keyframe recovers
                continue
        return None if last is None else to_jpeg(last.to_ndarray(format="bgr24"))

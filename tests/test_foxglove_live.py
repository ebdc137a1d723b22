"""`twip-record --port sim --foxglove PORT`: a real WebSocket client of Foxglove's protocol.

The client offers `foxglove.websocket.v1` and `foxglove.sdk.v1`: foxglove-sdk 0.30
names its protocol `foxglove.sdk.v1` (the same messages as foxglove.websocket.v1,
renamed; docs/viewers.md) and accepts only that name. It receives serverInfo and
the advertised channels, subscribes to /robot/telemetry and receives binary
message data frames (opcode 1: subscription id, log time, payload).
"""

from __future__ import annotations

import json
import socket
import struct
import time
from contextlib import closing
from pathlib import Path
from typing import Any

import pytest

from recorder import contract
from recorder.mcapscan import scan_file

from .livehelp import free_port, recording

pytestmark = pytest.mark.slow
SUBPROTOCOLS = ["foxglove.websocket.v1", "foxglove.sdk.v1"]


def _connect(port: int, proc: Any, timeout_s: float = 120, **kw: Any) -> Any:
    from websockets.sync.client import connect

    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return connect(f"ws://127.0.0.1:{port}", subprotocols=SUBPROTOCOLS, **kw)
        except OSError:
            if proc.poll() is not None:
                raise AssertionError(f"twip-record exited: {proc.communicate()[1]}") from None
            assert time.monotonic() < deadline, "the Foxglove server never answered"
            time.sleep(0.1)


def _file_channels(p: Path) -> dict[str, tuple[str, str]]:
    scan = scan_file(str(p), want=lambda _t: False)
    return {c.topic: (c.message_encoding, c.schema_name) for c in scan.channels.values()}


def test_a_protocol_client_gets_the_files_channels_and_live_telemetry(tmp_path: Path) -> None:
    port = free_port()
    with recording(tmp_path, "--foxglove", str(port)) as rec:
        ws = _connect(port, rec)
        advertised: dict[str, dict[str, Any]] = {}
        arrivals: list[tuple[float, int, bytes]] = []
        server_info = None
        sub_id = 42
        with ws:
            assert ws.subprotocol == "foxglove.sdk.v1"
            subscribed = False
            while True:
                try:
                    m = ws.recv(timeout=30)
                except Exception:  # the server closes when the trial ends
                    break
                if isinstance(m, str):
                    d = json.loads(m)
                    if d["op"] == "serverInfo":
                        server_info = d
                    elif d["op"] == "advertise":
                        for c in d["channels"]:
                            advertised[c["topic"]] = c
                    if not subscribed and contract.TELEMETRY.name in advertised:
                        cid = advertised[contract.TELEMETRY.name]["id"]
                        sub = {
                            "op": "subscribe",
                            "subscriptions": [{"id": sub_id, "channelId": cid}],
                        }
                        ws.send(json.dumps(sub))
                        subscribed = True
                else:
                    assert m[0] == 1  # message data
                    sid, log_time = struct.unpack_from("<IQ", m, 1)
                    assert sid == sub_id
                    arrivals.append((time.monotonic(), log_time, bytes(m[13:])))
        _, err = rec.communicate(timeout=60)
        assert rec.returncode == 0, err
    assert f"Foxglove live view at ws://127.0.0.1:{port}" in err
    assert server_info is not None and server_info["name"] == "twip-record"
    p = next(tmp_path.glob("*.mcap"))
    # the file's channels, with the file's encodings and schema names
    want = _file_channels(p)
    got = {t: (c["encoding"], c["schemaName"]) for t, c in advertised.items()}
    assert got == want
    tel = advertised[contract.TELEMETRY.name]
    assert tel["schemaEncoding"] == "jsonschema"
    assert json.loads(tel["schema"]) == contract.TELEMETRY.schema
    # >= 10 telemetry messages a second, live; each one the file's, byte for byte
    assert len(arrivals) > 100
    live_s = arrivals[-1][0] - arrivals[0][0]
    assert live_s > 5 and len(arrivals) / live_s >= 10
    scan = scan_file(str(p), want=lambda t: t == contract.TELEMETRY.name)
    (cid,) = scan.data
    # (one serial read gives its frames one log time: pairs, not a dict by log time)
    in_file = list(zip(scan.log[cid], scan.data[cid], strict=True))
    got = [(lt, data) for _, lt, data in arrivals]
    start = in_file.index(got[0])
    assert got == in_file[start : start + len(got)]  # every one from the first, in order


def test_a_stalled_client_leaves_the_trial_complete_with_no_lost_frames(tmp_path: Path) -> None:
    """It connects, subscribes to every channel (the camera's too) and never reads again."""
    port = free_port()
    with recording(tmp_path, "--foxglove", str(port)) as rec:
        deadline = time.monotonic() + 120
        while True:  # a socket whose receive buffer is tiny: the server's sends back up at once
            sock = socket.socket()
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
            try:
                sock.connect(("127.0.0.1", port))
                break
            except OSError:
                sock.close()
                assert rec.poll() is None, rec.communicate()[1]
                assert time.monotonic() < deadline, "the Foxglove server never answered"
                time.sleep(0.1)
        with closing(sock), _connect(port, rec, sock=sock, max_queue=1) as ws:
            advertised: dict[str, int] = {}
            until = time.monotonic() + 60
            # the camera as recorded: /camera/video (H.264, the default) or /camera/image
            while not set(contract.CAMERA_TOPICS) & set(advertised):
                assert time.monotonic() < until, f"no camera advertised: {sorted(advertised)}"
                m = ws.recv(timeout=30)
                if isinstance(m, str) and (d := json.loads(m))["op"] == "advertise":
                    advertised |= {c["topic"]: c["id"] for c in d["channels"]}
            (camera,) = set(contract.CAMERA_TOPICS) & set(advertised)
            assert camera == contract.CAMERA_VIDEO_TOPIC  # the default codec, served as stored
            subs = [{"id": i, "channelId": cid} for i, cid in enumerate(advertised.values())]
            ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
            # ... and from here on, never read. The trial (12 s) ends by itself and the recorder
            # with it: the SDK's graceful stop, ~50 s on such a client, is not waited for
            _, err = rec.communicate(timeout=45)
            ws.close_socket()
    assert rec.returncode == 0, err
    p = next(tmp_path.glob("*.mcap"))
    scan = scan_file(str(p))
    assert scan.finished and not scan.warnings
    by_topic = {c.topic: cid for cid, c in scan.channels.items()}
    last_stats = json.loads(scan.data[by_topic[contract.LINK_STATS.name]][-1])
    assert last_stats["lost_frames"] == 0 and last_stats["malformed"] == 0
    assert last_stats["connected"] is True and last_stats["reconnects"] == 0
    telemetry = len(scan.data[by_topic[contract.TELEMETRY.name]])
    assert telemetry >= 0.95 * 25 * 12  # 25 Hz for the scenario's 12 s: not slowed down
    assert len(scan.data[by_topic[camera]]) > 200
    assert "0 lost" in err

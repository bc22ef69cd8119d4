"""`analyze --foxglove`: a real WebSocket client sees the advertised channels and their messages,
with the MCAP output's topics, schemas and payloads."""

import json
import struct
import threading
import time
from pathlib import Path

import jsonschema
import pytest
import websocket
from mcap.reader import make_reader

from pagstream.analyzers.foxglove_sink import parse_address
from pagstream.analyzers.processes import free_port
from pagstream.errors import UsageError
from pagstream.recorders.mcap_io import FOXGLOVE_SCHEMAS

from .conftest import RECORDINGS
from .proc import finish, run, start, wait_line

SUBPROTOCOL = "foxglove.sdk.v1"  # what foxglove-sdk 0.30 speaks (foxglove.websocket.v1 is refused)


class Client:
    """A Foxglove WebSocket client: subscribes to every channel as it is advertised and keeps the
    decoded JSON messages per topic (binary frames: opcode 1, subscription id u32, log time u64)."""

    def __init__(self, url: str):
        self.ws = websocket.create_connection(url, subprotocols=[SUBPROTOCOL], timeout=0.2)
        self.info = json.loads(self.ws.recv())
        self.channels: dict[int, dict] = {}
        self.by_sub: dict[int, dict] = {}
        self.messages: dict[str, list[tuple[int, dict]]] = {}
        self.unadvertised: list[int] = []
        self.other: list[dict] = []
        self.refused: list[int] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                frame = self.ws.recv()
            except websocket.WebSocketTimeoutException:
                continue
            except (websocket.WebSocketConnectionClosedException, OSError):
                return
            if not frame:  # the server closed the connection
                return
            if isinstance(frame, bytes):
                op, sub, log_time = struct.unpack_from("<BIQ", frame)
                assert op == 1, "message data"
                topic = self.by_sub[sub]["topic"]
                self.messages.setdefault(topic, []).append((log_time, json.loads(frame[13:])))
                continue
            msg = json.loads(frame)
            if msg["op"] == "advertise":
                subs = []
                for ch in msg["channels"]:
                    self.channels[ch["id"]] = ch
                    self.by_sub[ch["id"]] = ch  # subscription id = channel id
                    subs.append({"id": ch["id"], "channelId": ch["id"]})
                self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
            elif msg["op"] == "unadvertise":
                self.unadvertised += msg["channelIds"]
            elif msg["op"] == "status" and msg["message"].startswith("Unknown channel ID: "):
                # foxglove-sdk 0.30 can refuse a subscription sent within microseconds of the
                # advertisement (its own race); the channel exists a moment later: ask again
                self.refused.append(int(msg["message"].rsplit(" ", 1)[1]))
                time.sleep(0.05)
                cid = self.refused[-1]
                self.ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": cid, "channelId": cid}]}))
            else:
                self.other.append(msg)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)
        self.ws.close()


def listening_address(port: int) -> str | None:
    """The local address a TCP port listens on, from /proc/net/tcp (hex IPv4, e.g. 0100007F)."""
    for line in Path("/proc/net/tcp").read_text().splitlines()[1:]:
        local, state = line.split()[1], line.split()[3]
        if state == "0A" and int(local.split(":")[1], 16) == port:
            return local.split(":")[0]
    return None


def test_a_websocket_client_receives_the_live_channels_as_the_mcap_output_has_them(tmp_path):
    ep, port = f"tcp/127.0.0.1:{free_port()}", free_port()
    out = tmp_path / "live.mcap"
    an = start("analyze", "--listen", ep, "--foxglove", str(port), "--record", str(out), "--idle", "1")
    try:
        wait_line(an, f"Foxglove live view on ws://127.0.0.1:{port}")
        wait_line(an, "analyzing")
        assert listening_address(port) == "0100007F", "bound to 127.0.0.1 when no host is given"
        client = Client(f"ws://127.0.0.1:{port}")
        assert client.info["op"] == "serverInfo" and client.info["name"] == "pagstream"
        assert run("replay", str(RECORDINGS / "XX.mcap"), "--rate", "1", "--connect", ep).returncode == 0
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and not any(
            m.get("final") for _, m in client.messages.get("/pag/hiro/annotation", [])
        ):
            time.sleep(0.1)
        hiro = {cid for cid, ch in client.channels.items() if ch["topic"].startswith("/pag/hiro/")}
        deadline = time.monotonic() + 10  # --idle 1: the robot is dropped a second after its last message
        while time.monotonic() < deadline and not hiro <= set(client.unadvertised):
            time.sleep(0.1)
        withdrawn = hiro <= set(client.unadvertised)
    finally:
        code, _, err = finish(an)
    client._thread.join(5)
    closed = not client._thread.is_alive()  # the server ended the connection when the analyzer stopped
    client.close()
    assert code == 0, err
    got = client.messages
    topics = {ch["topic"]: ch for ch in client.channels.values()}
    assert {f"/pag/hiro/{s}" for s in ("pose", "transition", "wrench", "grammar", "annotation", "log")} <= set(topics)
    assert all(ch["encoding"] == "json" and ch["schemaEncoding"] == "jsonschema" for ch in topics.values())
    assert topics["/pag/hiro/pose"]["schemaName"] == "foxglove.PoseInFrame"
    official = json.loads((FOXGLOVE_SCHEMAS / "foxglove.PoseInFrame.json").read_text())
    assert json.loads(topics["/pag/hiro/pose"]["schema"]) == official, "Foxglove's published schema, unchanged"
    for topic, msgs in got.items():
        validator = jsonschema.Draft202012Validator(json.loads(topics[topic]["schema"]))
        for _, m in msgs:
            validator.validate(m)
    assert len(got["/pag/hiro/pose"]) > 500, "poses arrive live (a few before the subscription may be missed)"
    assert any(m["message"].startswith("run 1 ends: outcome") for _, m in got["/pag/hiro/log"])
    # the same payloads as the MCAP file, from the first message the client subscribed in time for
    with open(out, "rb") as f:
        saved = {}
        for _, ch, m in make_reader(f).iter_messages(log_time_order=False):
            saved.setdefault(ch.topic, []).append((m.log_time, json.loads(m.data)))
    for topic in ("/pag/hiro/grammar", "/pag/hiro/annotation", "/pag/hiro/pose"):
        live = got[topic]
        assert live == saved[topic][len(saved[topic]) - len(live) :], topic
    for topic in ("/pag/hiro/grammar", "/pag/hiro/annotation", "/pag/hiro/outcome"):
        assert got.get(topic) == saved[topic], f"{topic}: advertised with the robot's first message, none missed"
    assert withdrawn, "a robot the analyzer dropped (--idle) has its channels unadvertised"
    assert closed, "the server closes the connection when the analyzer stops"
    assert client.other == [], "no other status or error from the server"


def test_the_address_defaults_to_loopback_and_a_port_in_use_is_one_line():
    assert parse_address("8765") == ("127.0.0.1", 8765)
    assert parse_address("0.0.0.0:9000") == ("0.0.0.0", 9000)
    assert parse_address("[::1]:9000") == ("::1", 9000)
    for bad in ("", "host:", "x:99999", "port"):
        with pytest.raises(UsageError, match="expects"):
            parse_address(bad)
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        taken = s.getsockname()[1]
        r = run("analyze", "--mcap", str(RECORDINGS / "XX.mcap"), "--foxglove", f"127.0.0.1:{taken}")
    assert r.returncode == 2
    assert f"pagstream: error: --foxglove 127.0.0.1:{taken}: cannot serve there" in r.stderr
    assert "Traceback" not in r.stderr

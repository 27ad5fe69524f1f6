"""A minimal Foxglove WebSocket protocol client for the tests: it
reads the server's advertisements, subscribes to channels by topic and decodes message
data (JSON channels as dicts, protobuf channels with their advertised schema)."""

from __future__ import annotations

import base64
import json
import struct
import time

from mcap.records import Schema
from mcap_protobuf.decoder import DecoderFactory
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

SUBPROTOCOL = "foxglove.sdk.v1"  # the SDK server's name for the Foxglove WebSocket protocol
MESSAGE_DATA = 0x01


class FoxgloveClient:
    def __init__(self, url: str, timeout: float = 20.0) -> None:
        deadline = time.monotonic() + timeout
        while True:  # the server may still be starting
            try:
                self._conn = connect(url, subprotocols=[SUBPROTOCOL], open_timeout=2,
                                     max_size=None)
                self.ws = self._conn.__enter__()  # websockets wants it used as a context
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.1)
        self.protocol = self.ws.subprotocol
        self.channels: dict[int, dict] = {}  # id -> advertisement
        self.server_info: dict = {}
        self._subs: dict[int, int] = {}  # subscription id -> channel id
        self._decoders: dict[int, object] = {}
        self.received: dict[str, list] = {}  # topic -> decoded messages

    def close(self) -> None:
        self._conn.__exit__(None, None, None)

    def topics(self) -> dict[str, dict]:
        return {c["topic"]: c for c in self.channels.values()}

    def _handle(self, frame: str | bytes) -> None:
        if isinstance(frame, str):
            msg = json.loads(frame)
            if msg.get("op") == "serverInfo":
                self.server_info = msg
            elif msg.get("op") == "advertise":
                for c in msg["channels"]:
                    self.channels[c["id"]] = c
            elif msg.get("op") == "unadvertise":
                for cid in msg["channelIds"]:
                    self.channels.pop(cid, None)
            return
        if frame[0] != MESSAGE_DATA:
            return
        sub_id, _log_time = struct.unpack_from("<IQ", frame, 1)
        cid = self._subs.get(sub_id)
        if cid is None or cid not in self.channels:
            return
        ch = self.channels[cid]
        payload = bytes(frame[13:])
        if ch["encoding"] == "json":
            value = json.loads(payload)
        else:
            value = self._decoder(ch)(payload)
        self.received.setdefault(ch["topic"], []).append(value)

    def _decoder(self, ch: dict):
        if ch["id"] not in self._decoders:
            schema = Schema(id=ch["id"], name=ch["schemaName"], encoding=ch["schemaEncoding"],
                            data=base64.b64decode(ch["schema"]))
            self._decoders[ch["id"]] = DecoderFactory().decoder_for(ch["encoding"], schema)
        return self._decoders[ch["id"]]

    def pump(self, seconds: float) -> None:
        """Handle what the server sends for ``seconds``."""
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            try:
                self._handle(self.ws.recv(timeout=min(left, 0.2)))
            except TimeoutError:
                pass
            except ConnectionClosed:
                return

    def wait_for(self, pred, timeout: float, what: str) -> None:
        end = time.monotonic() + timeout
        while not pred():
            if time.monotonic() > end:
                raise AssertionError(f"timed out waiting for {what}; advertised: "
                                     f"{sorted(self.topics())}")
            self.pump(0.1)

    def subscribe(self, topic: str) -> None:
        cid = self.topics()[topic]["id"]
        sub_id = len(self._subs) + 1
        self._subs[sub_id] = cid
        self.ws.send(json.dumps({"op": "subscribe",
                                 "subscriptions": [{"id": sub_id, "channelId": cid}]}))

#!/usr/bin/env python3
"""A client of `learner serve`, the activevln-rs policy server (standard library only; numpy
arrays are accepted as frames when numpy is installed).

    from policy_client import PolicyClient
    client = PolicyClient("http://127.0.0.1:8100")
    info = client.info()                       # image size, action table, limits
    episode = client.open("walk past the sofa and stop at the door")
    while True:
        reply = episode.step(frame)            # H x W x 3 uint8 RGB: numpy array, bytes or PNG
        for action_id in reply["primitives"]:  # VLN-CE ids: 0 STOP, 1 MOVE_FORWARD, 2/3 TURN
            ...                                # execute on the robot / in the simulator
        if reply["stop"] or reply["context_full"]:
            break
    episode.close()

As a command, it runs one episode over a list of frame files (PNG, any size) and prints each
turn's answer as a JSON line:

    python3 examples/policy_client.py --server http://127.0.0.1:8100 \\
        --instruction "go to the kitchen" docs/observation_64.png docs/observation_256.png
"""

import argparse
import http.client
import json
import sys
import urllib.parse


class ServerError(Exception):
    """A request the server refused: its HTTP status and message."""

    def __init__(self, status, message):
        super().__init__(f"HTTP {status}: {message}")
        self.status = status
        self.message = message


class PolicyClient:
    """The policy server at `base` (http://host:port)."""

    def __init__(self, base, timeout=60.0):
        url = urllib.parse.urlsplit(base)
        if url.scheme != "http" or not url.hostname:
            raise ValueError(f"{base!r}: expected http://host:port")
        self.host, self.port, self.timeout = url.hostname, url.port or 80, timeout
        self._conn = None

    def request(self, method, path, body=None, headers=None):
        """Sends one request; returns the decoded JSON answer (None for 204) or raises
        ServerError with the server's message."""
        for attempt in (0, 1):
            if self._conn is None:
                self._conn = http.client.HTTPConnection(self.host, self.port, timeout=self.timeout)
            try:
                self._conn.request(method, path, body=body, headers=headers or {})
                response = self._conn.getresponse()
                data = response.read()
                break
            except (http.client.HTTPException, ConnectionError):
                # A kept-alive connection the server closed: reconnect once.
                self._conn.close()
                self._conn = None
                if attempt:
                    raise
        if response.status >= 400:
            try:
                message = json.loads(data)["error"]
            except (ValueError, KeyError, TypeError):
                message = data.decode("utf-8", "replace")
            raise ServerError(response.status, message)
        return json.loads(data) if data else None

    def info(self):
        """The model: policy version, paradigm, image size, action table, limits."""
        return self.request("GET", "/v1/info")

    def open(self, instruction=None, tokens=None, temperature=None, seed=None):
        """Opens an episode with the instruction's text or its token ids; greedy unless a
        temperature is given."""
        body = {}
        if instruction is not None:
            body["instruction"] = instruction
        if tokens is not None:
            body["instruction_tokens"] = [int(t) for t in tokens]
        if temperature is not None:
            body["temperature"] = float(temperature)
        if seed is not None:
            body["seed"] = int(seed)
        opened = self.request(
            "POST", "/v1/episodes", json.dumps(body), {"Content-Type": "application/json"}
        )
        return Episode(self, opened)


class Episode:
    """One open episode on the server (its KV cache lives there)."""

    def __init__(self, client, opened):
        self.client = client
        self.id = opened["episode"]
        self.opened = opened

    def step(self, frame):
        """Sends a frame and returns the turn: tokens, token_names, primitives,
        primitive_names, stop, context_full, log_probs, policy_version.

        `frame` is PNG bytes, raw RGB bytes of the policy's size, or an H x W x 3 uint8 array
        (any size: the server resizes)."""
        headers = {"Content-Type": "application/octet-stream"}
        if isinstance(frame, (bytes, bytearray)) and frame[:8] == b"\x89PNG\r\n\x1a\n":
            headers["Content-Type"] = "image/png"
            body = bytes(frame)
        elif isinstance(frame, (bytes, bytearray)):
            body = bytes(frame)
        else:
            shape = getattr(frame, "shape", None)
            if shape is None or len(shape) != 3 or shape[2] != 3:
                raise ValueError("a frame is PNG bytes, raw RGB bytes or an H x W x 3 array")
            headers["X-Frame-Size"] = f"{shape[1]}x{shape[0]}"
            body = frame.astype("uint8").tobytes()
        return self.client.request("POST", f"/v1/episodes/{self.id}/step", body, headers)

    def close(self):
        """Closes the episode (it would expire when idle anyway)."""
        self.client.request("DELETE", f"/v1/episodes/{self.id}")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--server", default="http://127.0.0.1:8100")
    parser.add_argument("--instruction", required=True)
    parser.add_argument("frames", nargs="+", help="PNG files, one per turn")
    args = parser.parse_args(argv)
    client = PolicyClient(args.server)
    info = client.info()
    print(json.dumps({"info": {k: info[k] for k in ("policy_version", "image_size", "paradigm")}}))
    episode = client.open(args.instruction)
    print(json.dumps({"opened": episode.opened}))
    try:
        for path in args.frames:
            with open(path, "rb") as f:
                reply = episode.step(f.read())
            print(json.dumps({"frame": path, "turn": reply}))
            if reply["stop"] or reply["context_full"]:
                break
    finally:
        episode.close()
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except ServerError as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(1)

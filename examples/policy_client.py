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

or, with `--env`, it runs whole episodes: the simulator served by `drive --env-server` sends
each episode's instruction and frames, the policy server answers every frame, and the client
relays the answer's tokens back (`EnvClient` below), printing each episode's metrics and their
means. `drive` writes the trajectories as the dataset's submission file; against a greedy
server they are the run's own evaluation, episode for episode:

    drive --env-server 127.0.0.1:8200 --config runs/<run>/config.toml --out preds.json &
    python3 examples/policy_client.py --server http://127.0.0.1:8100 --env http://127.0.0.1:8200
"""

import argparse
import base64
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


class JsonHttp:
    """A keep-alive HTTP connection to `base` (http://host:port) answering JSON."""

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

    def post_json(self, path, body):
        """POSTs `body` as JSON; returns the decoded answer."""
        return self.request("POST", path, json.dumps(body), {"Content-Type": "application/json"})


class PolicyClient(JsonHttp):
    """The policy server (`learner serve`) at `base` (http://host:port)."""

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
        return Episode(self, self.post_json("/v1/episodes", body))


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


class EnvClient(JsonHttp):
    """The simulator served by `drive --env-server` at `base`: a split's episodes in order.
    Observations are dicts: `frame` (base64 of raw RGB, row-major) while `done` is false; on
    the first, `episode_id`, `instruction` and `instruction_tokens`; on the last, `end`
    ("stopped" or "early_stopped") and the episode's `metrics`."""

    def info(self):
        """The split, how many episodes it serves, the next one's index, the frame size."""
        return self.request("GET", "/v1/env")

    def open_episode(self):
        """Starts the next episode; its first observation."""
        return self.post_json("/v1/env/episodes", {})

    def turn(self, tokens, context_full=False):
        """Executes a policy's turn (its action tokens); the next observation."""
        return self.post_json(
            "/v1/env/turn", {"tokens": [int(t) for t in tokens], "context_full": context_full}
        )


def frame_bytes(observation):
    """The raw RGB bytes of an observation's frame."""
    return base64.b64decode(observation["frame"])


def run_episodes(policy, env):
    """Runs every episode `env` serves with `policy`'s greedy turns; yields each episode's
    last observation (its end and metrics)."""
    for _ in range(env.info()["episodes"]):
        obs = env.open_episode()
        tokens = obs.get("instruction_tokens") or None
        episode = policy.open(instruction=None if tokens else obs["instruction"], tokens=tokens)
        try:
            while not obs["done"]:
                reply = episode.step(frame_bytes(obs))
                obs = env.turn(reply["tokens"], reply["context_full"])
        finally:
            episode.close()
        yield obs


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--server", default="http://127.0.0.1:8100")
    parser.add_argument("--env", help="run whole episodes of `drive --env-server` at this URL")
    parser.add_argument("--instruction", help="the instruction (without --env)")
    parser.add_argument("frames", nargs="*", help="PNG files, one per turn (without --env)")
    args = parser.parse_args(argv)
    client = PolicyClient(args.server)
    if args.env:
        done = []
        for last in run_episodes(client, EnvClient(args.env)):
            print(json.dumps({"episode": last["episode_id"], "end": last["end"],
                              "metrics": last["metrics"]}))
            done.append(last["metrics"])
        keys = [k for k, v in (done[0] if done else {}).items() if isinstance(v, (int, float))]
        means = {k: sum(float(m[k]) for m in done) / len(done) for k in keys}
        print(json.dumps({"episodes": len(done), "mean": means}))
        return 0
    if not args.instruction or not args.frames:
        parser.error("without --env, an --instruction and frame files are needed")
    info = client.info()
    print(json.dumps({"info": {k: info[k] for k in ("policy_version", "image_size", "depth", "paradigm")}}))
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

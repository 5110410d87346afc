#!/usr/bin/env python3
"""Loads a policy exported by `learner checkpoint export <ckpt> --out DIR` into PyTorch and
checks it against the export's own check episode: every action token's log-prob, computed
here by teacher forcing over the whole episode, must equal the one the Rust code decoded
within 1e-4. Needs torch (the weights are read straight from the safetensors file; no other
package). Multi-turn and single-turn policies.

    python3 benches/torch_export.py DIR            # exit 0 when it reproduces, 1 otherwise

    from torch_export import ExportedPolicy
    policy = ExportedPolicy.load("DIR")
    logits = policy.forward_sequence(instruction_tokens, frames_u8, action_tokens_per_turn)
"""

import base64
import json
import math
import struct
import sys
from pathlib import Path

import torch
import torch.nn.functional as F


def read_safetensors(path):
    """name -> float32 tensor, from the file's JSON header and little-endian data."""
    raw = Path(path).read_bytes()
    (n,) = struct.unpack("<Q", raw[:8])
    header = json.loads(raw[8 : 8 + n])
    data = raw[8 + n :]
    out = {}
    for name, spec in header.items():
        if name == "__metadata__":
            continue
        if spec["dtype"] != "F32":
            raise ValueError(f"{path}: {name} is {spec['dtype']}, expected F32")
        a, b = spec["data_offsets"]
        t = torch.frombuffer(bytearray(data[a:b]), dtype=torch.float32)
        out[name] = t.reshape(spec["shape"]) if spec["shape"] else t
    return out


class ExportedPolicy(torch.nn.Module):
    """The policy of manifest["model"], weights in burn's layout (linear weights [in, out])."""

    def __init__(self, manifest, weights):
        super().__init__()
        self.cfg = manifest["config"]
        if self.cfg["paradigm"] not in ("multi_turn", "single_turn"):
            raise ValueError(f"paradigm {self.cfg['paradigm']}: not one this loader knows")
        self.w = weights

    @classmethod
    def load(cls, directory):
        d = Path(directory)
        manifest = json.loads((d / "manifest.json").read_text())
        if manifest.get("format") != "activevln-policy-export":
            raise ValueError(f"{d}: not an activevln-rs export")
        return cls(manifest, read_safetensors(d / "model.safetensors"))

    def linear(self, name, x):
        return x @ self.w[f"{name}.weight"] + self.w[f"{name}.bias"]

    def layer_norm(self, name, x):
        return F.layer_norm(
            x, x.shape[-1:], self.w[f"{name}.gamma"], self.w[f"{name}.beta"], eps=1e-5
        )

    def encode(self, frames_u8):
        """[n, H, W, 3] uint8 -> [n, K, d] visual tokens."""
        x = frames_u8.float().permute(0, 3, 1, 2) / 255.0 - 0.5
        i = 0
        while f"encoder.convs.{i}.weight" in self.w:
            x = F.conv2d(
                x, self.w[f"encoder.convs.{i}.weight"], self.w[f"encoder.convs.{i}.bias"],
                stride=2, padding=1,
            )
            x = F.gelu(x)
            i += 1
        x = self.linear("encoder.proj", x.reshape(x.shape[0], -1))
        return x.reshape(x.shape[0], self.cfg["visual_tokens"], self.cfg["d_model"])

    def block(self, i, x, key_masked):
        s, d = x.shape
        h = self.cfg["n_heads"]
        dh = d // h
        qkv = self.linear(f"blocks.{i}.qkv", self.layer_norm(f"blocks.{i}.ln1", x))
        q, k, v = (qkv[:, j * d : (j + 1) * d].reshape(s, h, dh).transpose(0, 1) for j in range(3))
        scores = q @ k.transpose(1, 2) / math.sqrt(dh)
        pos = torch.arange(s)
        blocked = (pos[None, :] > pos[:, None]) | (key_masked[None, :] & (pos[None, :] != pos[:, None]))
        scores = scores.masked_fill(blocked[None], float("-inf"))
        ctx = (scores.softmax(-1) @ v).transpose(0, 1).reshape(s, d)
        x = x + self.linear(f"blocks.{i}.out", ctx)
        y = self.linear(f"blocks.{i}.ff2", F.gelu(self.linear(f"blocks.{i}.ff1", self.layer_norm(f"blocks.{i}.ln2", x))))
        return x + y

    def forward_sequence(self, instruction, frames_u8, turns):
        """Teacher forcing over one episode: `instruction` token ids, `frames_u8` [T, H, W, C]
        (C = 3, or 4 with depth as the fourth channel),
        `turns[t]` the action tokens after frame t (a final STOP is not fed). Returns the
        action-head log-probs predicting each action token, one list per turn.

        Multi-turn: one sequence, the instruction then every turn's frame and tokens.
        Single-turn: one sequence per turn, the instruction, the last `history_frames` frames
        (oldest first) and that turn's tokens; no past actions."""
        w = self.w
        # Always max_instruction_len positions: truncated, or padded with pad ids (masked keys).
        n = self.cfg["max_instruction_len"]
        instruction = (list(instruction) + [0] * n)[:n]
        words = w["word_embed.weight"][torch.tensor(instruction, dtype=torch.long)]
        word_masked = [t == 0 for t in instruction]
        visual = self.encode(frames_u8)
        if self.cfg["paradigm"] == "single_turn":
            keep = self.cfg["history_frames"]
            out = []
            for t, tokens in enumerate(turns):
                seq = _Sequence(words, word_masked)
                for f in range(max(0, t + 1 - keep), t + 1):
                    seq.add(visual[f])
                at = seq.actions(w, tokens)
                logp = self._log_probs(seq)
                out.append([float(logp[p, tok]) for p, tok in at])
            return out
        seq = _Sequence(words, word_masked)
        at = []  # per turn: (position whose output predicts the token, token)
        for t, tokens in enumerate(turns):
            seq.add(visual[t])
            at.append(seq.actions(w, tokens))
        logp = self._log_probs(seq)
        return [[float(logp[p, tok]) for p, tok in turn] for turn in at]

    def _log_probs(self, seq):
        """The action head's log-probs at every position of `seq`."""
        x = torch.cat(seq.parts, 0)
        x = x + self.w["pos_embed.weight"][: x.shape[0]]
        key_masked = torch.tensor(seq.masked)
        for i in range(self.cfg["n_layers"]):
            x = self.block(i, x, key_masked)
        return self.linear("head", self.layer_norm("ln_f", x)).log_softmax(-1)


class _Sequence:
    """Input embeddings being laid out, with which positions are masked as keys."""

    def __init__(self, words, word_masked):
        self.parts, self.masked = [words], list(word_masked)

    def add(self, tokens):
        self.parts.append(tokens)
        self.masked += [False] * tokens.shape[0]

    def actions(self, w, tokens):
        """Feeds a turn's action tokens (STOP never); (position predicting it, token) each."""
        out = []
        for tok in tokens:
            out.append((len(self.masked) - 1, tok))
            if tok == 9:  # STOP is never fed
                break
            self.add(w["action_embed.weight"][tok : tok + 1])
        return out


def check(directory, tolerance=1e-4):
    policy = ExportedPolicy.load(directory)
    episode = json.loads((Path(directory) / "check_episode.json").read_text())
    s = episode["image_size"]
    frames = torch.stack([
        torch.frombuffer(bytearray(base64.b64decode(t["frame_rgb_base64"])), dtype=torch.uint8)
        .reshape(s, s, 4 if policy.cfg.get("depth") else 3)
        for t in episode["turns"]
    ])
    turns = [t["tokens"] for t in episode["turns"]]
    with torch.no_grad():
        ours = policy.forward_sequence(episode["instruction_tokens"], frames, turns)
    worst = 0.0
    n = 0
    for t, (mine, theirs) in enumerate(zip(ours, (t["log_probs"] for t in episode["turns"]))):
        for a, b in zip(mine, theirs):
            worst = max(worst, abs(a - b))
            n += 1
    print(f"{n} action tokens over {len(turns)} turns: max |log-prob difference| {worst:.2e} (tolerance {tolerance:g})")
    return worst <= tolerance


if __name__ == "__main__":
    if len(sys.argv) != 2:
        print(__doc__, file=sys.stderr)
        sys.exit(2)
    torch.set_num_threads(1)
    sys.exit(0 if check(sys.argv[1]) else 1)

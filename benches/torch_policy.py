#!/usr/bin/env python3
"""PyTorch-CPU reference for `policy_bench` (learner/src/bin/policy_bench.rs).

Rebuilds the quickstart policy of learner/src/policy.rs (PolicyConfig::default()) in PyTorch
and times the same training step on the same workload:

* forward + backward of loss = -sum(target log-probs)   (teacher forcing over whole sequences)
* the same with the CNN encoder frozen (its output detached)
* forward + backward + AdamW step (lr 1e-4, Burn's AdamWConfig defaults)

Tokens/s is computed exactly as the Rust bench does: real (unpadded) positions per batch divided
by the mean (or best) step time. The batch is 8 multi-turn sequences x 6 turns; instruction
positions are always max_instruction_len (64, padded and key-masked), each frame takes K=4
visual tokens, each turn 1..=3 action tokens plus END_OF_TURN. The Rust bench draws the turn
lengths from its own seeded RNG; this script builds sequences with the same total positions
and the same padded length (defaults: 854 positions, 888 padded = 8 x 111, what the Rust bench
prints on its first line), so both run the same tensor shapes.

Usage: python benches/torch_policy.py [--steps N] [--threads T] [--positions P] [--padded Q]
"""

import argparse
import math
import random
import statistics
import time

import torch
import torch.nn as nn
import torch.nn.functional as F

# PolicyConfig::default()
D_MODEL = 128
N_HEADS = 4
N_LAYERS = 3
D_FF = 512
VISUAL_TOKENS = 4
IMAGE_SIZE = 64
ENCODER_CHANNELS = [32, 64, 64, 64]
VOCAB_SIZE = 1000
MAX_INSTRUCTION_LEN = 64
MAX_SEQ_LEN = 512
MAX_CHUNK = 3
# learner/src/actions.rs
ACTION_VOCAB_SIZE = 11
END_OF_TURN = 10
MAX_MERGE = 3
PAD = 0
# policy_bench.rs
BATCH = 8
TURNS = 6


class ImageEncoder(nn.Module):
    """Stride-2 3x3 convs with GELU, then a linear map of the flat feature map to K tokens."""

    def __init__(self):
        super().__init__()
        convs = []
        c_in = 3
        for c in ENCODER_CHANNELS:
            convs.append(nn.Conv2d(c_in, c, 3, stride=2, padding=1))
            c_in = c
        self.convs = nn.ModuleList(convs)
        side = IMAGE_SIZE >> len(ENCODER_CHANNELS)
        self.proj = nn.Linear(c_in * side * side, VISUAL_TOKENS * D_MODEL)

    def forward(self, images):
        x = images
        for conv in self.convs:
            x = F.gelu(conv(x))
        n = x.shape[0]
        return self.proj(x.reshape(n, -1)).reshape(n, VISUAL_TOKENS, D_MODEL)


class Block(nn.Module):
    """Pre-LN block; attention is written out (qkv, heads, fused SDPA with an explicit mask)."""

    def __init__(self):
        super().__init__()
        d = D_MODEL
        self.ln1 = nn.LayerNorm(d)
        self.qkv = nn.Linear(d, 3 * d)
        self.out = nn.Linear(d, d)
        self.ln2 = nn.LayerNorm(d)
        self.ff1 = nn.Linear(d, D_FF)
        self.ff2 = nn.Linear(D_FF, d)

    def forward(self, x, attend):
        # attend: [b, 1, s, s] bool, True = may attend (Burn's mask is the negation).
        b, s, d = x.shape
        h = N_HEADS
        dh = d // h
        qkv = self.qkv(self.ln1(x))
        q, k, v = (
            t.reshape(b, s, h, dh).transpose(1, 2) for t in qkv.split(d, dim=2)
        )
        ctx = F.scaled_dot_product_attention(q, k, v, attn_mask=attend.expand(b, h, s, s))
        ctx = ctx.transpose(1, 2).reshape(b, s, d)
        x = x + self.out(ctx)
        return x + self.ff2(F.gelu(self.ff1(self.ln2(x))))


class Policy(nn.Module):
    def __init__(self, freeze_encoder=False):
        super().__init__()
        self.encoder = ImageEncoder()
        self.word_embed = nn.Embedding(VOCAB_SIZE, D_MODEL)
        self.action_embed = nn.Embedding(ACTION_VOCAB_SIZE, D_MODEL)
        self.pos_embed = nn.Embedding(MAX_SEQ_LEN, D_MODEL)
        self.blocks = nn.ModuleList([Block() for _ in range(N_LAYERS)])
        self.ln_f = nn.LayerNorm(D_MODEL)
        self.head = nn.Linear(D_MODEL, ACTION_VOCAB_SIZE)
        self.freeze_encoder = freeze_encoder

    def encode_frames(self, frames_u8):
        # frames_u8: [n, H, W, 3] uint8 (HWC bytes, as the Rust code receives them).
        images = frames_u8.permute(0, 3, 1, 2).float() / 255.0 - 0.5
        tokens = self.encoder(images)
        return tokens.detach() if self.freeze_encoder else tokens

    def forward_sequence(self, batch, frames_u8):
        """Teacher-forced forward; returns -sum of target log-probs (the bench's loss)."""
        rows, keymask, targets, loss_mask, b, t = batch
        d = D_MODEL
        vis = self.encode_frames(frames_u8).reshape(-1, d)
        table = torch.cat([self.word_embed.weight, self.action_embed.weight, vis], 0)
        x = table.index_select(0, rows).reshape(b, t, d) + self.pos_embed.weight[:t].unsqueeze(0)
        # Burn mask: masked = kk > q || (kk != q && padded[kk]); here attend = !masked.
        ar = torch.arange(t)
        causal = ar.unsqueeze(1) >= ar.unsqueeze(0)  # [q, k]: k <= q
        diag = ar.unsqueeze(1) == ar.unsqueeze(0)
        attend = causal.unsqueeze(0) & (~keymask.unsqueeze(1) | diag.unsqueeze(0))
        attend = attend.unsqueeze(1)  # [b, 1, t, t]
        for block in self.blocks:
            x = block(x, attend)
        logits = self.head(self.ln_f(x))
        logp = F.log_softmax(logits, dim=2).gather(2, targets.unsqueeze(2)).reshape(b, t)
        return -(logp * loss_mask).sum()


def turn_token_counts(positions, padded_len):
    """Per sequence, per turn, the token count (chunk + END_OF_TURN, 2..=MAX_CHUNK+1), with
    sum(sequence lengths) == positions and max(sequence length) == padded_len."""
    fixed = MAX_INSTRUCTION_LEN + TURNS * VISUAL_TOKENS
    lo, hi = TURNS * 2, TURNS * (MAX_CHUNK + 1)
    total = positions - BATCH * fixed
    top = padded_len - fixed
    rest = total - top
    assert lo <= top <= hi and (BATCH - 1) * lo <= rest <= (BATCH - 1) * top, (
        "positions/padded not reachable with this batch layout"
    )
    per_seq = [top] + [rest // (BATCH - 1) + (1 if i < rest % (BATCH - 1) else 0)
                       for i in range(BATCH - 1)]
    out = []
    for a in per_seq:
        turns = [a // TURNS + (1 if i < a % TURNS else 0) for i in range(TURNS)]
        assert all(2 <= n <= MAX_CHUNK + 1 for n in turns)
        out.append(turns)
    return out


def make_workload(positions, padded_len, rng):
    """Token layout of forward_sequence in policy.rs, for the bench's batch."""
    counts = turn_token_counts(positions, padded_len)
    l, k, v = MAX_INSTRUCTION_LEN, VISUAL_TOKENS, VOCAB_SIZE
    b = BATCH
    t = padded_len
    vis_base = v + ACTION_VOCAB_SIZE
    rows = [0] * (b * t)
    masked = [True] * (b * t)
    targets = [0] * (b * t)
    loss_mask = [0.0] * (b * t)
    real = 0
    for bi in range(b):
        instr = [rng.randrange(1, v) for _ in range(rng.randrange(20, 40))]
        instr = (instr + [PAD] * l)[:l]
        for p, w in enumerate(instr):
            rows[bi * t + p] = w
            masked[bi * t + p] = w == PAD
        p = l
        for turn in range(TURNS):
            f = bi * TURNS + turn
            for j in range(k):
                rows[bi * t + p + j] = vis_base + f * k + j
                masked[bi * t + p + j] = False
            p += k
            n = counts[bi][turn]
            toks = [rng.randrange(0, 3 * MAX_MERGE) for _ in range(n - 1)] + [END_OF_TURN]
            for tok in toks:
                targets[bi * t + p - 1] = tok
                loss_mask[bi * t + p - 1] = 1.0
                rows[bi * t + p] = v + tok
                masked[bi * t + p] = False
                p += 1
        real += p
    assert real == positions
    batch = (
        torch.tensor(rows, dtype=torch.long),
        torch.tensor(masked, dtype=torch.bool).reshape(b, t),
        torch.tensor(targets, dtype=torch.long).reshape(b, t),
        torch.tensor(loss_mask, dtype=torch.float32).reshape(b, t),
        b,
        t,
    )
    return batch


def timed(step, steps, warmup):
    times = []
    for i in range(steps + warmup):
        t0 = time.perf_counter()
        step()
        if i >= warmup:
            times.append(time.perf_counter() - t0)
    return times


def report(what, times, positions):
    mean = statistics.fmean(times)
    med = statistics.median(times)
    best = min(times)
    print(
        f"{what}: mean {mean * 1e3:.1f} ms, median {med * 1e3:.1f} ms, min {best * 1e3:.1f} ms "
        f"per step: {positions / mean:.0f} tokens/s (mean), {positions / med:.0f} (median), "
        f"{positions / best:.0f} (best)"
    )


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=10, help="timed steps (Rust default 10)")
    ap.add_argument("--warmup", type=int, default=2, help="warm-up steps (Rust uses 2)")
    ap.add_argument("--threads", type=int, default=2, help="torch.set_num_threads")
    ap.add_argument("--positions", type=int, default=854, help="real positions (Rust line 1)")
    ap.add_argument("--padded", type=int, default=888, help="padded positions (Rust line 1)")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()

    default_threads = torch.get_num_threads()
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    rng = random.Random(args.seed)
    assert args.padded % BATCH == 0
    padded_len = args.padded // BATCH
    batch = make_workload(args.positions, padded_len, rng)
    frames = torch.randint(0, 256, (BATCH * TURNS, IMAGE_SIZE, IMAGE_SIZE, 3), dtype=torch.uint8)

    policy = Policy()
    n_params = sum(p.numel() for p in policy.parameters())
    print(
        f"torch {torch.__version__}: quickstart policy: {n_params} parameters, "
        f"{torch.get_num_threads()} threads (default {default_threads}), "
        f"batch {BATCH} x {TURNS} turns, {args.positions} positions ({args.padded} padded)"
    )
    print(f"  backends: mkldnn={torch.backends.mkldnn.is_available()}, "
          f"capability={torch.backends.cpu.get_cpu_capability()}")

    def fwd_bwd(model):
        def step():
            model.zero_grad(set_to_none=True)
            loss = model.forward_sequence(batch, frames)
            loss.backward()
        return step

    report("forward+backward", timed(fwd_bwd(policy), args.steps, args.warmup), args.positions)

    frozen = Policy(freeze_encoder=True)
    report("forward+backward, frozen encoder",
           timed(fwd_bwd(frozen), args.steps, args.warmup), args.positions)

    # burn::optim::AdamWConfig::new(): betas (0.9, 0.999), epsilon 1e-5, weight decay 1e-4.
    optim = torch.optim.AdamW(policy.parameters(), lr=1e-4, betas=(0.9, 0.999), eps=1e-5,
                              weight_decay=1e-4)

    def adamw_step():
        optim.zero_grad(set_to_none=True)
        loss = policy.forward_sequence(batch, frames)
        loss.backward()
        optim.step()

    report("forward+backward+AdamW", timed(adamw_step, args.steps, args.warmup), args.positions)
    assert math.isfinite(policy.forward_sequence(batch, frames).item())


if __name__ == "__main__":
    main()

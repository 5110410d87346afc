#!/usr/bin/env bash
# The paper's efficiency ablation: mean rollout time per RL iteration over 25 GRPO iterations
# (8 prompts x 4 rollouts, 2 actors) for the full system, then with dynamic early stopping,
# scene preloading and scene caching each turned off in turn. Starts RL from an IL checkpoint
# so no training precedes it. Prints measured means; BENCHMARKS.md records them.
#
#   cargo build --release
#   benches/rollout_ablation.sh runs/quickstart-readme/checkpoints/step_002000
set -euo pipefail
ckpt=${1:?usage: benches/rollout_ablation.sh <IL checkpoint dir>}
iters=${ITERATIONS:-25}
cd "$(dirname "$0")/.."
declare -A actor=(
  [full]="early_stop = true\npreload = true\nscene_cache = true"
  [no_early_stop]="early_stop = false\npreload = true\nscene_cache = true"
  [no_preload]="early_stop = true\npreload = false\nscene_cache = true"
  [no_cache]="early_stop = true\npreload = false\nscene_cache = false"
)
results=()
for variant in full no_early_stop no_preload no_cache; do
  cfg=$(mktemp --suffix .toml)
  dir="runs/ablate-$variant-$(date +%s)"
  printf '[run]\nname = "ablate"\nactors = 2\n\n[dataset]\nconfig = "configs/dataset_quickstart.toml"\n\n[policy]\nmax_instruction_len = 96\n\n[actor]\n%b\n\n[rl]\niterations = %d\nval_every = %d\nval_episodes = 10\ninit_checkpoint = "%s"\n\n[rl.grpo]\nlr = 3e-4\n' \
    "${actor[$variant]}" "$iters" "$iters" "$ckpt" > "$cfg"
  target/release/launch --config "$cfg" --run-dir "$dir" > "$dir.out" 2>&1 || { cat "$dir.out"; exit 1; }
  mean=$(python3 -c "import json,sys; r=[json.loads(l)['seconds_rollout'] for l in open('$dir/rl_log.jsonl')]; print(f'{sum(r)/len(r):.3f}')")
  results+=("$variant $mean")
  rm -f "$cfg"
done
full=$(echo "${results[0]}" | cut -d' ' -f2)
echo "mean rollout seconds per RL iteration over $iters iterations (2 actors, 8x4 rollouts):"
for r in "${results[@]}"; do
  set -- $r
  python3 -c "print(f'  {\"$1\":<14} {float($2):7.3f} s  ({(float($2)/float($full)-1)*100:+.1f}% vs full)')"
done

#!/usr/bin/env bash
# Paper-scale SDAC ± CoR on point-goal1 on one GPU, within 10 minutes of wall clock.
#
#   bash pipelines/gpu/sdac_paper_scale.sh                 # on a machine with a CUDA GPU
#   DEVICE=cpu STEPS=... bash pipelines/gpu/sdac_paper_scale.sh   # anything else: see the knobs
#
# What it runs (the paper's SDAC: 2×512 ReLU nets, 5 envs, an update every 1,000 steps on
# 10,000 replayed transitions, 20 critic epochs; CoR with the paper's kernel and additive
# shaping, λr 0.1, λc 0.01):
#   1. experts: scripted controllers (greedy = reward expert, cautious = safe expert), EPISODES
#      each (or STORE=path reuses a built and fitted store, e.g. the claim table's TRPO/TRC one);
#   2. the store and its fit (paper kernel);
#   3. SDAC and SDAC + CoR for each seed in SEEDS, all runs in parallel (one CPU core each for
#      the env and the λ-recursion, the GPU shared), each stopped at STEPS or when the
#      training budget BUDGET_S runs out (SIGINT: the newest checkpoint stays), checkpointing
#      every CKPT_EVERY updates;
#   4. EVAL_EPISODES held-out evaluation episodes per run (mean action), and the report table.
# The steps each run reached are printed at the end (its metrics.csv's last env_steps).
#
# Budget (10 minutes): setup ≈ 1 min, training BUDGET_S = 420 s, evaluation and report
# ≈ 1–2 min. No GPU was at hand when this was written: how many steps fit is an estimate —
# an update at 2×512 is ≈ 25–35 s on a 2-core CPU and, with the networks on a GPU, should be
# bounded by the CPU-side λ-recursion and the env (≈ 0.5–1 s per 1,000 steps a run), i.e.
# ≈ 300–600 k steps per run for 3 seeds × ± CoR = 6 parallel runs on a 16-core GPU host; the
# script does not depend on the estimate (the budget stops the runs), and its last lines say
# what was reached. The paper's SDAC row (17.5 reward, 24.5 cost) took 5 M steps: this is the
# anchor, not the expectation, at a few hundred thousand.
#
# The knobs (environment variables):
#   OUT=.corkit/gpu-sdac   DEVICE=cuda   SEEDS="0 1 2"   STEPS=2000000   BUDGET_S=420
#   EPISODES=20 (expert episodes per set)   EVAL_EPISODES=20   CKPT_EVERY=5   ENV=point-goal1
#   STORE= (a fitted store to reuse)   THREADS=1 (torch CPU threads per run)
#   SET="" (extra `--set KEY=VALUE` words for every run, e.g. the tests' tiny dry run)
set -euo pipefail

OUT=${OUT:-.corkit/gpu-sdac}
DEVICE=${DEVICE:-cuda}
SEEDS=${SEEDS:-"0 1 2"}
STEPS=${STEPS:-2000000}
BUDGET_S=${BUDGET_S:-420}
EPISODES=${EPISODES:-20}
EVAL_EPISODES=${EVAL_EPISODES:-20}
CKPT_EVERY=${CKPT_EVERY:-5}
ENV=${ENV:-point-goal1}
STORE=${STORE:-}
THREADS=${THREADS:-1}
SET=${SET:-}
CORKIT=${CORKIT:-corkit}

start=$(date +%s)
say() { printf '[%4ds] %s\n' "$(( $(date +%s) - start ))" "$*"; }
logs="$OUT/logs"
mkdir -p "$OUT/runs" "$logs"

if [ -z "$STORE" ]; then
    say "experts: $EPISODES episodes each of greedy (reward) and cautious (safe) on $ENV"
    $CORKIT collect --expert reward --env "$ENV" --controller greedy -n "$EPISODES" --dataset gpu-reward \
        --root "$OUT/datasets" > "$logs/collect-reward.log"
    $CORKIT collect --expert safe --env "$ENV" --controller cautious -n "$EPISODES" --dataset gpu-safe \
        --root "$OUT/datasets" > "$logs/collect-safe.log"
    STORE="$OUT/stores/experts"
    say "store and fit (paper kernel): $STORE"
    $CORKIT store build --reward gpu-reward --safe gpu-safe --root "$OUT/datasets" --out "$STORE" --force \
        > "$logs/store.log"
    $CORKIT fit --store "$STORE" > "$logs/fit.log"
fi

sets=()
for kv in $SET; do sets+=(--set "$kv"); done

runs=()
for seed in $SEEDS; do
    for cor in off on; do
        run="$OUT/runs/sdac-cor-$cor-s$seed"
        flags=()
        [ "$cor" = on ] && flags=(--cor --store "$STORE")
        # a rerun continues where the last one stopped
        if [ -f "$run/config.toml" ]; then
            cmd=($CORKIT train --resume "$run" --steps "$STEPS" --device "$DEVICE")
        else
            cmd=($CORKIT train --algo sdac --env "$ENV" --steps "$STEPS" --seed "$seed" --out "$run"
                 --device "$DEVICE" --threads "$THREADS" --checkpoint-every "$CKPT_EVERY" --no-tensorboard
                 --set "hidden_sizes=[512, 512]" "${sets[@]}" "${flags[@]}")
        fi
        # SIGINT at the budget: the trainer stops as on Ctrl-C, its newest checkpoint stays
        timeout -s INT -k 30 "$BUDGET_S" "${cmd[@]}" > "$logs/$(basename "$run").train.log" 2>&1 &
        runs+=("$run")
    done
done
say "training ${#runs[@]} runs on $DEVICE (budget ${BUDGET_S} s, up to $STEPS steps each)"
wait
say "training done"

for run in "${runs[@]}"; do
    if [ -d "$run/checkpoints" ] && ls "$run"/checkpoints/iter-*.pt > /dev/null 2>&1; then
        $CORKIT eval --run "$run" --episodes "$EVAL_EPISODES" > "$logs/$(basename "$run").eval.log" 2>&1 &
    fi
done
wait
say "evaluated; report: $OUT/report"
$CORKIT report "$OUT"/runs/* --group-by algo,cor --out "$OUT/report" --no-plots > "$logs/report.log" 2>&1 || true
sed -n '1,40p' "$OUT/report/report.md" 2>/dev/null || true

for run in "${runs[@]}"; do
    # the last metrics row's env_steps: how far the budget let the run get
    steps=$(awk -F, 'NR == 1 { for (i = 1; i <= NF; i++) if ($i == "env_steps") c = i } END { print (NR > 1 ? $c : 0) }' \
            "$run/metrics.csv" 2>/dev/null || echo 0)
    say "$(basename "$run"): $steps env steps"
done
say "done in $(( $(date +%s) - start )) s"

#!/usr/bin/env bash
# Train the default model (configs/default_cpu.yaml) on CC0 synthetic data, in the background.
#
#   scripts/train_default.sh            start in the background (nohup + setsid), print PID/log
#   scripts/train_default.sh status     is it running, last log lines; epoch, img/s, ETA, last val
#   scripts/train_default.sh stop       SIGTERM the job (training checkpoints the step in flight)
#   scripts/train_default.sh run        the job itself, in the foreground
#
# Idempotent and safe to re-run after a kill at any moment: a lock lets one job run at a time;
# `asgpose synth` skips complete shards and redoes the partial one; training continues from
# last.pt (written atomically) with --resume. Everything lives OUTSIDE the repository in
# $ASGPOSE_WORK (default /work/asgpose-work):
#   synth/val_v3_128/     2,000 validation crops (--split val: identities disjoint from train)
#   synth/train_v3_128/   48,000 training crops
#   runs/default_v6/ last.pt, best.pt (lowest synthetic val MAE), metrics.jsonl, config.json
#   logs/train_default.log, train_default.pid
# The recipe's renders are engine VERSION 3 (DATA_TAG v3), which the current engine (VERSION 4)
# cannot make: the script uses them when complete and otherwise stops with a one-line pointer
# to MODEL_CARD.md ("Reproduce"), which renders them at commit 578b328. DATA_TAG=v4 (with a
# config whose data roots say v4) renders with the current engine instead.
#
# Environment: ASGPOSE_ASSETS (MakeHuman CC0 assets; default ../shared/assets/makehuman),
# ASGPOSE_AFLW_YAW (real yaw-only validation set, research-only, monitored never trained on;
# default ../shared/data/aflw-yaw-val, skipped when absent), CONFIG (the recipe, default
# configs/default_cpu.yaml; relative to the repo), N_TRAIN, RENDER_WORKERS, DATA_TAG,
# TRAIN_SET (space-separated trainer overrides, e.g. TRAIN_SET="epochs=20": on a resume they
# change the run's own config, so a run is lengthened with it), EXTRA_TRAIN (more training
# renders a recipe lists, as space-separated NAME:N:SEED, rendered into synth/NAME with
# --split train before training, e.g. EXTRA_TRAIN="train_v5s1_128:152000:1").
set -euo pipefail

REPO=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
WORK=${ASGPOSE_WORK:-/work/asgpose-work}
PY=${ASGPOSE_PYTHON:-$REPO/.venv/bin/python}
ASSETS=${ASGPOSE_ASSETS:-$REPO/../shared/assets/makehuman}
AFLW=${ASGPOSE_AFLW_YAW:-$REPO/../shared/data/aflw-yaw-val}
N_TRAIN=${N_TRAIN:-48000}
N_VAL=${N_VAL:-2000}
SIZE=128
RENDER_WORKERS=${RENDER_WORKERS:-2}
DATA_TAG=${DATA_TAG:-v3}
RUN=$WORK/runs/${RUN_NAME:-default_v6}
CONFIG=$(cd "$REPO" && realpath "${CONFIG:-configs/default_cpu.yaml}")
LOG=$WORK/logs/train_default.log
PIDFILE=$WORK/train_default.pid
LOCK=$WORK/train_default.lock

log() { echo "[$(date -u +%FT%TZ)] $*"; }

running_pid() {
    local pid
    flock -n "$LOCK" true 2>/dev/null && return 1
    pid=$(cat "$PIDFILE" 2>/dev/null) || return 1
    [[ -n $pid ]] && kill -0 "$pid" 2>/dev/null && echo "$pid"
}

cmd_start() {
    mkdir -p "$WORK/logs"
    # The lock, not the PID file, says whether a job runs (a PID can be stale or reused).
    # It is taken here and inherited by the job, so two quick starts cannot both launch one.
    exec 9>"$LOCK"
    if ! flock -n 9; then
        echo "already running: PID $(cat "$PIDFILE" 2>/dev/null || echo '?'), log $LOG"
        return 0
    fi
    echo "[$(date -u +%FT%TZ)] start requested" >>"$LOG"
    ASGPOSE_TD_LOCKED=1 setsid nohup "$0" run >>"$LOG" 2>&1 </dev/null &
    echo $! >"$PIDFILE"
    echo "started: PID $! (process group leader), log $LOG, work folder $WORK"
}

cmd_status() {
    if pid=$(running_pid); then echo "running: PID $pid"; else echo "not running"; fi
    echo "log: $LOG"
    [[ -f $LOG ]] && tr '\r' '\n' <"$LOG" | grep -v '^\s*$' | tail -n 5
    # Epoch, img/s, ETA and the last validation, from the run's own files.
    [[ -f $RUN/config.json ]] && "$PY" -c 'import sys; from asgpose.train import run_status
print(run_status(sys.argv[1]))' "$RUN"
    return 0
}

cmd_stop() {
    if pid=$(running_pid); then
        # The script only: it forwards SIGTERM to the trainer, which finishes the step in
        # flight and checkpoints it. (Signalling the group would kill the data-loader
        # workers first and lose the steps since the last periodic checkpoint.)
        kill -TERM "$pid"
        echo "sent SIGTERM to PID $pid; it exits after writing last.pt"
    else
        echo "not running"
    fi
}

# render DIR N SPLIT ENGINE [SEED]: skip a complete folder; render DATA_TAG's engine version
# (resuming a partial one) when this code still renders it (engine.ENGINE_VERSIONS: DATA_TAG=v5
# renders VERSION 5 with a later engine); refuse one it cannot make.
render() {
    local dir=$1 n=$2 split=$3 engine=$4 seed=${5:-0} version=${DATA_TAG#v}
    if grep -q '"complete": true' "$dir/manifest.json" 2>/dev/null; then
        log "$dir: complete, not rendered again"
        return 0
    fi
    if ! "$PY" -c 'import sys; from asgpose.synth.engine import ENGINE_VERSIONS
sys.exit(sys.argv[1] not in ENGINE_VERSIONS)' "$version"; then
        log "error: $dir is missing or partial and this engine ($engine) cannot render" \
            "$DATA_TAG: render it as MODEL_CARD.md (Reproduce) says"
        exit 2
    fi
    log "render $split: $n images at $SIZE px into $dir (engine version $version)"
    "$PY" -m asgpose.cli synth --n "$n" --out "$dir" --size "$SIZE" \
        --workers "$RENDER_WORKERS" --seed "$seed" --split "$split" \
        --engine-version "$version" & child=$!; wait $child
}

cmd_run() {
    mkdir -p "$WORK/logs" "$WORK/synth" "$WORK/runs"
    if [[ ${ASGPOSE_TD_LOCKED:-} != 1 ]]; then
        exec 9>"$LOCK"
        if ! flock -n 9; then
            log "another train_default.sh job holds $LOCK; nothing to do"
            return 0
        fi
    fi
    unset ASGPOSE_TD_LOCKED
    echo $$ >"$PIDFILE"
    child=0
    trap 'log "SIGTERM: stopping"; [[ $child -gt 0 ]] && kill -TERM $child 2>/dev/null;
          wait $child 2>/dev/null; exit 143' TERM INT
    export ASGPOSE_ASSETS=$ASSETS
    # OpenMP's own wait policy (spin briefly, then sleep): OMP_WAIT_POLICY=PASSIVE, once set
    # here for runs that shared the cores with equal-priority jobs, cost the step 40-50 % on
    # an otherwise idle machine (session 10, EXPERIMENTS.md). Run other work beside a training
    # under `nice -n 19` instead; set OMP_WAIT_POLICY yourself to override.
    export TQDM_MININTERVAL=${TQDM_MININTERVAL:-60}
    cd "$WORK"
    log "train_default.sh: repo $REPO, work $WORK, git $(git -C "$REPO" rev-parse --short HEAD \
        2>/dev/null || echo '?')"

    local engine
    engine=v$("$PY" -c 'from asgpose.synth.engine import VERSION; print(VERSION)')
    render synth/val_"$DATA_TAG"_$SIZE "$N_VAL" val "$engine"
    render synth/train_"$DATA_TAG"_$SIZE "$N_TRAIN" train "$engine"
    local spec name n seed
    for spec in ${EXTRA_TRAIN:-}; do
        IFS=: read -r name n seed <<<"$spec"
        [[ -n $name && -n $n && -n $seed ]] || {
            log "error: EXTRA_TRAIN entry '$spec' is not NAME:N:SEED"; exit 2; }
        render "synth/$name" "$n" train "$engine" "$seed"
    done

    # Temporary files of a checkpoint write that a kill -9 interrupted.
    rm -f "$RUN"/.last.pt.tmp* "$RUN"/.best.pt.tmp* 2>/dev/null || true
    local args=()
    if [[ -f $RUN/last.pt ]]; then
        args=(--resume)
        if [[ ! -d $AFLW ]] && grep -q '"aflw-yaw"' "$RUN/config.json" 2>/dev/null; then
            args+=(--set "data.monitor=[]")
        fi
        log "resume training from $RUN/last.pt"
    else
        args=(--config "$CONFIG")
        if [[ -d $AFLW ]]; then
            args+=(--set "data.monitor=[{format: aflw-yaw, root: $(cd "$AFLW" && pwd), \
name: aflw-yaw}]")
        else
            log "no $AFLW: training without the real-face monitor"
        fi
        log "start training into $RUN"
    fi
    local kv
    for kv in ${TRAIN_SET:-}; do args+=(--set "$kv"); done
    # A crash (not a stop) is retried from last.pt a few times.
    local tries=0 rc=0
    while :; do
        rc=0
        "$PY" -m asgpose.cli train --out "$RUN" "${args[@]}" & child=$!
        wait $child || rc=$?
        [[ $rc -eq 0 ]] && { log "training finished"; break; }
        tries=$((tries + 1))
        log "training exited with code $rc (try $tries)"
        # 2: bad config or data; 130 / 143: someone interrupted the trainer itself.
        [[ $tries -ge 3 || $rc -eq 2 || $rc -eq 130 || $rc -eq 143 ]] && {
            log "not retrying"; exit "$rc"; }
        sleep 30
        args=(--resume)  # the overrides are in last.pt's config now
    done
}

case "${1:-start}" in
    start) cmd_start ;;
    run) cmd_run ;;
    status) cmd_status ;;
    stop) cmd_stop ;;
    *) echo "usage: $0 [start|status|stop|run]" >&2; exit 2 ;;
esac

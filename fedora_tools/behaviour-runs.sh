#!/usr/bin/env bash
# Long behaviour-training runs on a shared machine, and committing their state so a fresh clone resumes them.
#
#   fedora_tools/behaviour-runs.sh start ENV...   start (or resume) each run in the background: niced, one thread
#   fedora_tools/behaviour-runs.sh status         pid, checkpoint step and latest evaluation of each run
#   fedora_tools/behaviour-runs.sh commit         commit behaviour-training/ (the runs' committed state) on HEAD
#
# Run from the repository root. Logs and pids: .behaviour-runs/<env>.log / .pid (git-ignored). A run resumes from
# its last checkpoint: with the local replay buffer when .behaviour-runs/ survived, else from the committed state.
set -euo pipefail
cd "$(git rev-parse --show-toplevel)"
LOCAL=.behaviour-runs
mkdir -p "$LOCAL"

running() { [[ -f "$LOCAL/$1.pid" ]] && kill -0 "$(cat "$LOCAL/$1.pid")" 2>/dev/null; }

start() {
  if ! .venv/bin/python -c "import sbx" 2>/dev/null; then
    echo "the train extra is not installed: make .venv/.installed-stamp && .venv/bin/pip install -e '.[train,test]'" >&2
    exit 1
  fi
  # setsid makes a new session, and with the kernel's scheduler autogroups a session competes as one group
  # whatever its members' nice value, so the group is niced too (measured: three runs under plain nice 19
  # took 40 % of a core each from a nice-0 job until their autogroups were set to 19).
  NICE_SESSION='echo 19 >/proc/self/autogroup 2>/dev/null || true; exec nice -n 19 "$@"'
  for env_id in "$@"; do
    if running "$env_id"; then
      echo "$env_id: already running (pid $(cat "$LOCAL/$env_id.pid"))"
      continue
    fi
    # one thread each: torch, OpenMP and XLA would otherwise each spin up a pool per core
    OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 \
      XLA_FLAGS="--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1" \
      setsid nohup bash -c "$NICE_SESSION" _ .venv/bin/fedora data train-behaviour "$env_id" --no-progress \
      >>"$LOCAL/$env_id.log" 2>&1 </dev/null &
    echo $! >"$LOCAL/$env_id.pid"
    echo "$env_id: started, pid $!, log $LOCAL/$env_id.log"
  done
}

status() {
  for dir in behaviour-training/*/; do
    env_id=$(basename "$dir")
    pid=stopped
    running "$env_id" && pid="pid $(cat "$LOCAL/$env_id.pid")"
    last=$(tail -n 1 "$dir/evaluations.jsonl" 2>/dev/null || true)
    echo "$env_id ($pid): $(grep -o '"checkpoint_step": [0-9]*' "$dir/run.json" 2>/dev/null || echo 'no checkpoint'); last evaluation $last"
  done
}

commit() {
  git add behaviour-training
  if git diff --cached --quiet -- behaviour-training; then
    echo "behaviour-training: nothing new to commit"
    return
  fi
  summary=$(for dir in behaviour-training/*/; do
    printf '%s %s, ' "$(basename "$dir")" "$(grep -o '"checkpoint_step": [0-9]*' "$dir/run.json" | grep -o '[0-9]*$')"
  done)
  git commit --quiet -m "Behaviour training state: ${summary%, } (steps at the last checkpoint)" -- behaviour-training
  git log --oneline -n 1
}

case "${1:-}" in
  start) shift; start "$@" ;;
  status) status ;;
  commit) commit ;;
  *) sed -n '2,9p' "$0" >&2; exit 2 ;;
esac

#!/usr/bin/env bash
# The README's CPU recipe ("A whole job on a CPU"), run as written, timed end to end.
#
# SmolLM2-135M-Instruct behind `websynth serve openai` as the policy, the example site's scripts
# as world model and reward, SQLite, the search API and one Celery worker; then
# `websynth submit --example --iterations 3 --follow`. The services listen on ports from
# CPU_RECIPE_PORT (default 18000) and the jobs go to their own queue, so the run does not meet
# another stack on this machine. Prints the job's wall time; the logs stay in $RUN_DIR.
set -euo pipefail
cd "$(dirname "$0")/.."
BASE=${CPU_RECIPE_PORT:-18000}
RUN_DIR=${RUN_DIR:-$(mktemp -d /tmp/cpu-recipe.XXXX)}
export PATH="$PWD/.venv/bin:$PATH"
mkdir -p "$RUN_DIR" && cd "$RUN_DIR"
pids=()
cleanup() { for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done; wait 2>/dev/null || true; }
trap cleanup EXIT

# --- the README's recipe (its .env block), ports and queue moved --------------------------------
export WEBSYNTH_DATABASE_URL=sqlite:///$RUN_DIR/websynth.db
export WEBSYNTH_POLICY__LLM__BACKEND=openai
export WEBSYNTH_POLICY__LLM__BASE_URL=http://127.0.0.1:$BASE/v1
export WEBSYNTH_POLICY__LLM__MODEL=smollm2-135m-instruct
export WEBSYNTH_POLICY__CONSTRAIN_ACTIONS=true
export WEBSYNTH_POLICY__LLM__TIMEOUT_S=${CPU_TIMEOUT_S:-600}
export WEBSYNTH_POLICY__LLM__MAX_TOKENS=${CPU_MAX_TOKENS:-128}
export WEBSYNTH_POLICY__SAMPLES_PER_ROUND=${CPU_SAMPLES:-3}
export WEBSYNTH_POLICY__MAX_ROUNDS=1
export WEBSYNTH_SEARCH__PARALLEL=${CPU_PARALLEL:-1}
for role in world_model reward; do
  export WEBSYNTH_${role^^}__LLM__BACKEND=scripted WEBSYNTH_${role^^}__LLM__SCRIPT=example_site.scripted:$role
done
export WEBSYNTH_POLICY__PORT=$((BASE + 101)) WEBSYNTH_WORLD_MODEL__PORT=$((BASE + 102))
export WEBSYNTH_REWARD__PORT=$((BASE + 103)) WEBSYNTH_SEARCH__PORT=$((BASE + 100))
export WEBSYNTH_SEARCH__QUEUE=websynth.cpu-recipe.$BASE WEBSYNTH_SEARCH__CACHE_NAMESPACE=cpu-recipe-$BASE
export WEBSYNTH_API_URL=http://127.0.0.1:$((BASE + 100))
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}

start=$(date +%s)
websynth serve openai --port "$BASE" --threads "$OMP_NUM_THREADS" > openai.log 2>&1 & pids+=($!)
websynth serve policy > policy.log 2>&1 & pids+=($!)
websynth serve world-model > world_model.log 2>&1 & pids+=($!)
websynth serve reward > reward.log 2>&1 & pids+=($!)
websynth db upgrade > db.log 2>&1
websynth serve search > search.log 2>&1 & pids+=($!)
websynth worker --pool solo > worker.log 2>&1 & pids+=($!)
sleep 5
# beside --follow (whose bar redraws in place on a terminal), one `websynth status` every 15 s,
# so the log shows the phase throughout
( while sleep 15; do
    id=$(curl -s "$WEBSYNTH_API_URL/v1/jobs?limit=1" | python3 -c 'import json,sys; print(json.load(sys.stdin)["items"][0]["id"])' 2>/dev/null) || continue
    echo "--- $(date +%T)"; websynth status "$id" 2>&1
  done ) > status.log 2>&1 & pids+=($!)
websynth submit --example --iterations 3 --follow --interval 2 | tee submit.log
end=$(date +%s)
job=$(grep -o 'submitted job [0-9a-f-]*' submit.log | awk '{print $3}')
websynth show "$job" | tee show.log
cat status.log
echo "CPU recipe: $((end - start)) s from the first command to the job's end (logs in $RUN_DIR)"

#!/usr/bin/env bash
# The expert sweep of docs/results.md ("The expert against the policy"): each line one setting,
# measured with `polish-dist bench expert` into docs/results/expert/<env>/<name>/. Resumable: a
# setting whose expert.json exists is skipped. Each setting names its guard: the configs' own
# default ("default") is the guarded rollout expert. Usage: sweep.sh ENV POLICY EPISODES STARTS JOBS NAME...
set -euo pipefail
cd "$(dirname "$0")/../../.."
env=$1 policy=$2 episodes=$3 starts=$4 jobs=$5
shift 5
pd=${POLISH_DIST:-.venv/bin/polish-dist}
config=configs/$(echo "${env%%-*}" | tr '[:upper:]' '[:lower:]').yaml
tag=$(basename "$(dirname "$policy")")
for name in "$@"; do
    case $name in
        authors)   s="search.num_actions=32 search.simulations=8 search.rollout_steps=0 search.guard=none search.dirichlet_weight=0.5" ;;
        k8h32) s="search.num_actions=8 search.simulations=0 search.rollout_steps=32 search.guard=none" ;;
        k8h16) s="search.num_actions=8 search.simulations=0 search.rollout_steps=16 search.guard=none" ;;
        k8h64) s="search.num_actions=8 search.simulations=0 search.rollout_steps=64 search.guard=none" ;;
        k4h32) s="search.num_actions=4 search.simulations=0 search.rollout_steps=32 search.guard=none" ;;
        k16h32) s="search.num_actions=16 search.simulations=0 search.rollout_steps=32 search.guard=none" ;;
        k8h32std3) s="search.num_actions=8 search.simulations=0 search.rollout_steps=32 search.sample_std=0.3 search.guard=none" ;;
        k8h32std2) s="search.num_actions=8 search.simulations=0 search.rollout_steps=32 search.sample_std=0.2 search.guard=none" ;;
        mcts_k8h32s2) s="search.num_actions=8 search.simulations=2 search.rollout_steps=32 search.guard=none" ;;
        mcts_k8h16s8) s="search.num_actions=8 search.simulations=8 search.rollout_steps=16 search.guard=none" ;;
        k8h32g)    s="search.num_actions=8 search.simulations=0 search.rollout_steps=32 search.guard=return_to_go" ;;
        k8h64g)    s="search.num_actions=8 search.simulations=0 search.rollout_steps=64 search.guard=return_to_go" ;;
        authorsg)  s="search.num_actions=32 search.simulations=8 search.rollout_steps=0 search.guard=return_to_go search.dirichlet_weight=0.5" ;;
        default)   s="" ;;
        *) echo "unknown setting $name" >&2; exit 2 ;;
    esac
    out=docs/results/expert/$tag/$name
    [ -f "$out/expert.json" ] && { echo "skip $out"; continue; }
    sets=(); for kv in $s; do sets+=(--set "$kv"); done
    [[ $name == default ]] || sets+=(--set search.dirichlet_weight=0)
    [[ $name == authors* ]] && sets+=(--set search.dirichlet_weight=0.5)
    echo "== $env $tag $name: ${sets[*]}"
    "$pd" bench expert --config "$config" --init "$policy" "${sets[@]}" \
        --episodes "$episodes" --starts "$starts" --rollouts 4 --jobs "$jobs" --out "$out"
done

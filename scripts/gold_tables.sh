#!/usr/bin/env bash
# Old gold against this tree's gold, as the markdown tables of the results entry "Gold v4":
#   scripts/gold_tables.sh OLD_TREE RUN_DIR OUT [NEW_TREE]
# OLD_TREE: a checkout of the earlier code (e.g. `git worktree add --detach /tmp/gold_old fc6520f~1`); RUN_DIR: a
# finished run whose samples both golds score; OUT: a folder for the JSONs and tables; NEW_TREE: the tree of the new
# gold (default: this checkout). Each fuzzer runs against each gold (the fuzzer changed with the gold, so a
# violation count is read against the fuzzer that found it): a copy of each tree with the other's fuzz.py.
set -euo pipefail
old=$(realpath "$1"); run=$(realpath "$2"); out=$(realpath -m "$3")
here=$(cd "$(dirname "$0")/.." && pwd); new=$(realpath "${4:-$here}")
py=${PYTHON:-$here/.venv/bin/python}
gv=$here/scripts/gold_versions.py
seeds=${SEEDS:-0 1 2 3}
files=${FILES:-sft/demos.jsonl sft/samples.jsonl ppo/ppo_b0.05/samples.jsonl dpo/dpo_b0.1/samples.jsonl}
export HF_HUB_OFFLINE=1 OMP_NUM_THREADS=1
mkdir -p "$out"

hybrid() {  # $1: the tree whose gold, $2: the tree whose fuzzer, $3: where
    rm -rf "$3"; mkdir -p "$3"; cp -r "$1/pipeline" "$1/data" "$3/"; cp "$2/pipeline/world/fuzz.py" "$3/pipeline/world/"
}
hybrid "$old" "$new" "$out/tree_old_gold_new_fuzzer"
hybrid "$new" "$old" "$out/tree_new_gold_old_fuzzer"
specs=()
for combo in "old gold, old fuzzer:$old" "new gold, old fuzzer:$out/tree_new_gold_old_fuzzer" \
             "old gold, new fuzzer:$out/tree_old_gold_new_fuzzer" "new gold, new fuzzer:$new"; do
    label=${combo%%:*}; tree=${combo#*:}; tag=$(echo "$label" | tr -c 'a-z\n' '_')
    paths=()
    for s in $seeds; do
        PYTHONPATH=$tree "$py" "$new/scripts/fuzz_gold.py" --seed "$s" --out "$out/fuzz_${tag}_s$s.json" > /dev/null
        paths+=("$out/fuzz_${tag}_s$s.json")
    done
    specs+=("$label=$(IFS=,; echo "${paths[*]}")")
done
"$py" "$gv" fuzz-table "${specs[@]}" > "$out/fuzz_table.md"

PYTHONPATH=$old "$py" "$new/tests/world/test_gold_adversarial.py" > "$out/adversarial_old.txt"
PYTHONPATH=$new "$py" "$new/tests/world/test_gold_adversarial.py" > "$out/adversarial_new.txt"
"$py" "$gv" adversarial-table "old gold=$out/adversarial_old.txt" "new gold=$out/adversarial_new.txt" \
    > "$out/adversarial_table.md"

# shellcheck disable=SC2086
PYTHONPATH=$old "$py" "$gv" score "$run" --files $files --out "$out/old.json" > /dev/null
# shellcheck disable=SC2086
PYTHONPATH=$new "$py" "$gv" score "$run" --files $files --out "$out/new.json" > /dev/null
"$py" "$gv" compare "$out/old.json" "$out/new.json" --markdown --labels ${LABELS:-demonstrator SFT PPO DPO} \
    > "$out/compare_table.md"
for f in $files; do
    PYTHONPATH=$new "$py" "$gv" flips "$out/old.json" "$out/new.json" "$f" --top 4
done > "$out/flips.txt"
cat "$out/fuzz_table.md" "$out/adversarial_table.md" "$out/compare_table.md" "$out/flips.txt"

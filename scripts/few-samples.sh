#!/usr/bin/env bash
# Stage 2 on sessions with few samples a step (docs/stage2.md, "Steps with few samples"): every
# device of seven classes (device seeds 1-3) is fitted on a session of N samples a step (noise
# seed 1) and its coefficients judged on the device's noise-free session, so that the stage-2
# RMS is the fitted curve's error against the truth. Prints "class seed N x y z" per fit, and
# with a second binary the geometric mean, median and range of AFTER / BEFORE per N.
# Usage: scripts/few-samples.sh BIN [BIN_AFTER]   (e.g. a release build of each commit)
set -euo pipefail
WORK=$(mktemp -d)
trap 'rm -rf "$WORK"' EXIT
run() {
    local bin=$1
    for class in paper table2-literal dead-zone asymmetry cubic tanh mixture; do
        for device in 1 2 3; do
            "$bin" simulate --class $class --device-seed $device --noise 0 --samples 2 > "$WORK/truth.csv"
            for n in 3 10 30; do
                "$bin" simulate --class $class --device-seed $device --seed 1 --samples $n > "$WORK/fit.csv"
                "$bin" fit --format json --min-samples 2 "$WORK/fit.csv" > "$WORK/c.json"
                "$bin" evaluate --format json --min-samples 1 --coefficients "$WORK/c.json" \
                    "$WORK/truth.csv" > "$WORK/e.json"
                python3 -c "
import json, sys
axes = json.load(open(sys.argv[1]))['axes']
print('$class $device $n', ' '.join('%.5f' % axes[a]['rms_stage2_dps'] for a in 'xyz'))" "$WORK/e.json"
            done
        done
    done
}
run "$1" | tee "$WORK/before.txt"
[ $# -lt 2 ] && exit 0
run "$2" > "$WORK/after.txt"
python3 - "$WORK/before.txt" "$WORK/after.txt" <<'PY'
import math, statistics, sys
read = lambda f: {tuple(l.split()[:3]): list(map(float, l.split()[3:])) for l in open(f)}
before, after = read(sys.argv[1]), read(sys.argv[2])
for n in ('3', '10', '30'):
    ratios = [a / b for k in before if k[2] == n for a, b in zip(after[k], before[k])]
    geo = math.exp(statistics.mean(math.log(r) for r in ratios))
    print(f'{n:>2} samples a step, after / before over {len(ratios)} axes: geometric mean {geo:.3f}, '
          f'median {statistics.median(ratios):.3f}, {min(ratios):.3f}..{max(ratios):.3f}')
PY

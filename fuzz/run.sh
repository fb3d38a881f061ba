#!/usr/bin/env bash
# Run one fuzz target from a fresh clone: install cargo-fuzz (pinned) if missing, build the
# target, seed its corpus, fuzz for RUNS inputs with the project's flags, and say at the end
# how many inputs ran, how fast, and whether anything crashed.
#
#   bash fuzz/run.sh TARGET [RUNS]        from the repository root or from fuzz/
#
# TARGET: parse_model, parse_record, dbg, thresholds, cli. RUNS: default 1000.
# Exit status: 0 when RUNS inputs ran without a finding, 1 on a crash, timeout or out-of-memory
# (the reproducer is under fuzz/artifacts/TARGET/ and is replayed at the end to show the
# panic message), 2 on a usage or set-up error.
#
# Environment (all optional):
#   FUZZ_SANITIZER=address   build with AddressSanitizer (needs RUSTC_BOOTSTRAP, set here;
#                            a separate build in fuzz/target-asan). Default: none (fuzz/target-noasan).
#   FUZZ_DEBUG_ASSERTIONS=1  build with debug assertions and overflow checks.
#   FUZZ_SEED=N              libFuzzer's random seed (default: chosen by libFuzzer, printed).
#   FUZZ_MAX_TIME=S          stop after S seconds even if RUNS are not reached.
#   FUZZ_TIMEOUT=S, FUZZ_MAX_LEN=B, FUZZ_SLOW=S   override the per-target defaults below.
#   FUZZ_FLAGS="..."         extra libFuzzer flags, appended.
#   FUZZ_LOG=FILE            where the log goes (default fuzz/logs/TARGET-DATE.log).
#   FUZZ_NICE=N              niceness of the build and the fuzzer (default 19).
#   CARGO_FUZZ_VERSION=X     the cargo-fuzz to install (default below).
set -euo pipefail

CARGO_FUZZ_VERSION="${CARGO_FUZZ_VERSION:-0.13.2}"
TARGETS="parse_model parse_record dbg thresholds cli"

die() {
  echo "fuzz/run.sh: $*" >&2
  exit 2
}

usage() {
  sed -n '2,11p' "$0" | sed 's/^# \{0,1\}//' >&2
  exit 2
}

[ $# -ge 1 ] && [ $# -le 2 ] || usage
TARGET="$1"
RUNS="${2:-1000}"
case " $TARGETS " in
  *" $TARGET "*) ;;
  *) die "unknown target \`$TARGET\` (one of: $TARGETS)" ;;
esac
case "$RUNS" in
  '' | *[!0-9]*) die "RUNS must be a whole number of inputs, got \`$RUNS\`" ;;
esac

# fuzz/ is where this script is, whichever folder it was started from.
FUZZ_DIR="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
cd "$FUZZ_DIR"
[ -f Cargo.toml ] && [ -f "fuzz_targets/$TARGET.rs" ] || die "cannot find fuzz/Cargo.toml and fuzz_targets/$TARGET.rs next to this script ($FUZZ_DIR)"

command -v cargo >/dev/null 2>&1 || die "cargo not found: install a stable Rust toolchain (https://rustup.rs) first"
NICE="${FUZZ_NICE:-19}"
NICE_CMD=(nice -n "$NICE")

# cargo-fuzz, pinned. It needs nightly-only compiler flags: on the stable toolchain
# RUSTC_BOOTSTRAP=1 enables them (only for the fuzz builds, which have their own target dirs).
export RUSTC_BOOTSTRAP=1
have="$(cargo fuzz --version 2>/dev/null || true)"
if [ "$have" != "cargo-fuzz $CARGO_FUZZ_VERSION" ]; then
  echo "== installing cargo-fuzz $CARGO_FUZZ_VERSION (found: ${have:-none})"
  "${NICE_CMD[@]}" cargo install --locked cargo-fuzz --version "$CARGO_FUZZ_VERSION" ||
    die "could not install cargo-fuzz $CARGO_FUZZ_VERSION (crates.io reachable? set CARGO_FUZZ_VERSION to another version)"
fi

SANITIZER="${FUZZ_SANITIZER:-none}"
case "$SANITIZER" in
  none) TARGET_DIR=target-noasan ;;
  address) TARGET_DIR=target-asan ;;
  *) die "FUZZ_SANITIZER must be none or address, got \`$SANITIZER\`" ;;
esac
BUILD_FLAGS=(-s "$SANITIZER" --target-dir "$TARGET_DIR")
if [ "${FUZZ_DEBUG_ASSERTIONS:-0}" = 1 ]; then
  BUILD_FLAGS+=(--debug-assertions)
fi

# Per-target defaults: dictionary, largest input, per-input timeout, slow-unit report (s).
DICT=""
MAX_LEN=4096
TIMEOUT=5
SLOW=1
CLOSE_FD=""
case "$TARGET" in
  parse_model | dbg) DICT=model.dict ;;
  parse_record) DICT=record.dict ;;
  thresholds)
    DICT=thresholds.dict
    MAX_LEN=16384
    ;;
  cli)
    # Each input runs a command (simulations, calibrations): slower, and it prints.
    DICT=model.dict
    TIMEOUT=30
    SLOW=5
    CLOSE_FD="-close_fd_mask=3"
    # One fuzz process uses one core: the CLI's parallel calibration and campaign too.
    export RAYON_NUM_THREADS="${RAYON_NUM_THREADS:-1}"
    ;;
esac
MAX_LEN="${FUZZ_MAX_LEN:-$MAX_LEN}"
TIMEOUT="${FUZZ_TIMEOUT:-$TIMEOUT}"
SLOW="${FUZZ_SLOW:-$SLOW}"

echo "== building $TARGET (sanitizer: $SANITIZER, $TARGET_DIR/)"
"${NICE_CMD[@]}" cargo fuzz build "${BUILD_FLAGS[@]}" "$TARGET" ||
  die "the build of $TARGET failed (see above)"
BIN="$(ls -d "$TARGET_DIR"/*/release/"$TARGET" 2>/dev/null | head -n 1 || true)"
[ -n "$BIN" ] && [ -x "$BIN" ] || die "built, but no binary $TARGET_DIR/<triple>/release/$TARGET"

echo "== seeding corpus/$TARGET"
if [ "$TARGET" = thresholds ]; then
  THRESHOLDS_BIN="$BIN" sh ./seed.sh
else
  sh ./seed.sh
fi
CORPUS="corpus/$TARGET"
mkdir -p "$CORPUS" "artifacts/$TARGET" logs

LOG="${FUZZ_LOG:-logs/$TARGET-$(date -u +%Y%m%dT%H%M%SZ).log}"
mkdir -p "$(dirname "$LOG")"
FLAGS=(
  -runs="$RUNS"
  -max_len="$MAX_LEN"
  -timeout="$TIMEOUT"
  -rss_limit_mb=2048
  -report_slow_units="$SLOW"
  -print_final_stats=1
  -artifact_prefix="artifacts/$TARGET/"
)
[ -n "$DICT" ] && FLAGS+=(-dict="$DICT")
[ -n "$CLOSE_FD" ] && FLAGS+=("$CLOSE_FD")
[ -n "${FUZZ_SEED:-}" ] && FLAGS+=(-seed="$FUZZ_SEED")
[ -n "${FUZZ_MAX_TIME:-}" ] && FLAGS+=(-max_total_time="$FUZZ_MAX_TIME")
# shellcheck disable=SC2206
[ -n "${FUZZ_FLAGS:-}" ] && FLAGS+=(${FUZZ_FLAGS})

# Findings already there are not this run's.
before="$(ls "artifacts/$TARGET" 2>/dev/null | sort || true)"
commit="$(git -C .. rev-parse --short HEAD 2>/dev/null || echo unknown)"
dirty="$(git -C .. status --porcelain -- crates 2>/dev/null | head -n 1 || true)"
{
  echo "== $(date -u +%FT%TZ) target=$TARGET runs=$RUNS commit=$commit${dirty:+ (crates/ modified)} sanitizer=$SANITIZER"
  echo "== $BIN $CORPUS ${FLAGS[*]}"
} | tee "$LOG"
start=$(date +%s)
set +e
"${NICE_CMD[@]}" "$BIN" "$CORPUS" "${FLAGS[@]}" 2>&1 | tee -a "$LOG"
status=${PIPESTATUS[0]}
set -e
elapsed=$(($(date +%s) - start))

new="$(comm -13 <(echo "$before") <(ls "artifacts/$TARGET" 2>/dev/null | sort) | grep -v '^$' || true)"
findings="$(echo "$new" | grep -E '^(crash|timeout|oom|leak)-' || true)"
slow="$(echo "$new" | grep -c '^slow-unit-' || true)"
done_runs="$(grep -Eo 'stat::number_of_executed_units: [0-9]+' "$LOG" | tail -n 1 | awk '{print $2}')"
exec_s="$(grep -Eo 'stat::average_exec_per_sec: +[0-9]+' "$LOG" | tail -n 1 | awk '{print $2}')"
peak="$(grep -Eo 'stat::peak_rss_mb: +[0-9]+' "$LOG" | tail -n 1 | awk '{print $2}')"

{
  echo
  echo "== summary: $TARGET at $commit${dirty:+ (crates/ modified)}, sanitizer $SANITIZER"
  echo "   runs done:  ${done_runs:-unknown} of $RUNS in ${elapsed} s"
  echo "   exec/s:     ${exec_s:-unknown} (libFuzzer's average; runs / wall time: $(( ${done_runs:-0} / (elapsed > 0 ? elapsed : 1) )))"
  echo "   peak RSS:   ${peak:-unknown} MB"
  echo "   slow units: $slow new (over ${SLOW} s, in artifacts/$TARGET/)"
  echo "   corpus:     $(ls "$CORPUS" | wc -l) files in fuzz/$CORPUS"
  echo "   log:        fuzz/$LOG"
} | tee -a "$LOG"

if [ -n "$findings" ]; then
  # Replay the first without -close_fd_mask: the panic message and where it happened.
  first="$(echo "$findings" | head -n 1)"
  {
    echo "   CRASHED: libFuzzer exit status $status, new findings:"
    for f in $findings; do
      echo "     fuzz/artifacts/$TARGET/$f"
    done
    echo "== replaying artifacts/$TARGET/$first"
  } | tee -a "$LOG"
  set +e
  RUST_BACKTRACE=1 timeout 120 "$BIN" "artifacts/$TARGET/$first" 2>&1 | head -n 80 | tee -a "$LOG"
  set -e
  echo "   minimize: cd fuzz && RUSTC_BOOTSTRAP=1 cargo fuzz tmin ${BUILD_FLAGS[*]} $TARGET artifacts/$TARGET/$first" | tee -a "$LOG"
  exit 1
fi
if [ "$status" -ne 0 ]; then
  echo "   FAILED: libFuzzer exit status $status without a reproducer (see the log)" | tee -a "$LOG"
  exit 1
fi
echo "   no crash, no timeout, no out-of-memory" | tee -a "$LOG"

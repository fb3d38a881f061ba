#!/bin/sh
# Populate the working corpora (fuzz/corpus/, not tracked) from the repository's models and
# measurement files and the hand-made seeds in fuzz/seeds/. Run from anywhere.
#
# corpus/thresholds: real thresholds files of models/ema.bg and mutated variants, written by
# the `thresholds` fuzz binary itself (so that the model hash, the residual names and the
# format are those of the current code): pass its path in THRESHOLDS_BIN (fuzz/run.sh
# thresholds does). Without it only the hand-made seeds in seeds/thresholds/ are copied.
# corpus/cli: structured inputs (`arbitrary`): any bytes decode to a command line, but not
# fewer than the input type's minimum size (shorter inputs are skipped), so the seeds are
# the model files and the measurement seeds taken as raw bytes, and seeds/cli/: hand-made
# inputs that decode to calibrate, simulate, diagnose and campaign runs of rc.bg,
# mass_spring_damper.bg and ema.bg that succeed.
set -e
cd "$(dirname "$0")"
mkdir -p corpus/parse_model corpus/parse_record corpus/dbg corpus/thresholds corpus/cli
# Prefixed by origin: the same file name occurs in several folders.
for dir in models tests/models tests/models/numerics tests/malformed; do
  [ -d "../$dir" ] || continue
  for f in "../$dir"/*.bg; do
    if [ -f "$f" ]; then
      name="$(echo "$dir" | tr / _)_$(basename "$f")"
      cp "$f" "corpus/parse_model/$name"
      cp "$f" "corpus/dbg/$name"
      cp "$f" "corpus/cli/$name"
    fi
  done
done
cp seeds/parse_record/* corpus/parse_record/
for f in seeds/parse_record/*; do
  cp "$f" "corpus/cli/record_$(basename "$f")"
done
if [ -d ../tests/malformed_measurements ]; then
  for f in ../tests/malformed_measurements/*; do
    cp "$f" "corpus/parse_record/malformed_measurements_$(basename "$f")"
  done
fi
cp seeds/cli/* corpus/cli/
if [ -d seeds/thresholds ]; then
  cp seeds/thresholds/* corpus/thresholds/
fi
if [ -n "${THRESHOLDS_BIN:-}" ]; then
  empty="$(mktemp)"
  # One run of the binary on an empty input: it writes the seeds when it builds its
  # Diagnoser of models/ema.bg.
  BGFDI_FUZZ_WRITE_SEEDS=corpus/thresholds "$THRESHOLDS_BIN" "$empty" >/dev/null 2>"$empty.log" || {
    cat "$empty.log" >&2
    rm -f "$empty" "$empty.log"
    echo "seed.sh: $THRESHOLDS_BIN could not write the thresholds seeds" >&2
    exit 1
  }
  rm -f "$empty" "$empty.log"
fi
for t in parse_model parse_record dbg thresholds cli; do
  printf '%s ' "corpus/$t: $(ls corpus/$t | wc -l) files;"
done
echo

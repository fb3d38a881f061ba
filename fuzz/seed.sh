#!/bin/sh
# Populate the working corpora (fuzz/corpus/, not tracked) from the repository's models and
# measurement files and the hand-made seeds in fuzz/seeds/. Run from anywhere.
set -e
cd "$(dirname "$0")"
mkdir -p corpus/parse_model corpus/parse_record
# Prefixed by origin: the same file name occurs in several folders.
for dir in models tests/models tests/models/numerics tests/malformed; do
  [ -d "../$dir" ] || continue
  for f in "../$dir"/*.bg; do
    [ -f "$f" ] && cp "$f" "corpus/parse_model/$(echo "$dir" | tr / _)_$(basename "$f")"
  done
done
cp seeds/parse_record/* corpus/parse_record/
if [ -d ../tests/malformed_measurements ]; then
  for f in ../tests/malformed_measurements/*; do
    cp "$f" "corpus/parse_record/malformed_measurements_$(basename "$f")"
  done
fi
echo "corpus/parse_model: $(ls corpus/parse_model | wc -l) files, corpus/parse_record: $(ls corpus/parse_record | wc -l) files"

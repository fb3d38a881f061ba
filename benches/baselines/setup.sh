#!/usr/bin/env bash
# Create (or update) the virtual environment of the SciPy baseline at
# benches/baselines/.venv and install the pinned packages of requirements.txt.
# Safe to run again: an existing environment is reused, pip skips what is installed.
#
#   bash benches/baselines/setup.sh            # uses python3 from PATH
#   PYTHON=/usr/bin/python3.12 bash benches/baselines/setup.sh
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
venv="$here/.venv"
req="$here/requirements.txt"
py="${PYTHON:-python3}"

missing() {
    cat >&2 <<MSG
setup.sh: $1
The baseline needs Python 3 (3.11 or later) with the venv module (and ensurepip).
On Debian or Ubuntu install it with:
    apt-get install -y python3 python3-venv
then run this script again.
MSG
    exit 2
}

command -v "$py" >/dev/null 2>&1 || missing "'$py' was not found on PATH."
"$py" -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else 1)' \
    || missing "'$py' is $("$py" -V 2>&1); 3.11 or later is needed by the pinned numpy and scipy."
"$py" -c 'import venv, ensurepip' >/dev/null 2>&1 \
    || missing "'$py' has no working venv/ensurepip module."

if [ -x "$venv/bin/python" ] && "$venv/bin/python" -c 'import sys' >/dev/null 2>&1; then
    echo "setup.sh: reusing $venv"
else
    rm -rf "$venv"
    echo "setup.sh: creating $venv with $("$py" -V 2>&1)"
    if ! "$py" -m venv "$venv"; then
        rm -rf "$venv"
        missing "'$py -m venv' failed."
    fi
fi

"$venv/bin/python" -m pip install --quiet --disable-pip-version-check -r "$req"
"$venv/bin/python" - <<'PY'
import sys, numpy, scipy, pyarrow
print("setup.sh: ready: Python %s, numpy %s, scipy %s, pyarrow %s"
      % (sys.version.split()[0], numpy.__version__, scipy.__version__, pyarrow.__version__))
PY
echo "setup.sh: run e.g. benches/baselines/.venv/bin/python benches/baselines/ema_scipy.py --teval"

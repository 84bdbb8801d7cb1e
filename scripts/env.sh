# Sourced by ./indrive, scripts/test and .ci/run: the build environment, set up on first use.
#
# - Cargo's build folder: $CARGO_TARGET_DIR, else ~/.cache/indrive-target when it exists
#   (incremental builds across clones), else ./target.
# - libtorch for the learner comes from the PyPI wheel torch==2.13.0 (the version tch 0.26
#   requires) in one Python virtual environment, created once: $INDRIVE_VENV, else
#   ~/.cache/indrive-venv when it exists, else ./.venv. The build finds libtorch through
#   that Python (LIBTORCH_USE_PYTORCH=1) and writes its folder into the binaries' rpath.
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
if [ -z "${CARGO_TARGET_DIR:-}" ]; then
  if [ -d "$HOME/.cache/indrive-target" ]; then
    export CARGO_TARGET_DIR="$HOME/.cache/indrive-target"
  else
    export CARGO_TARGET_DIR="$repo/target"
  fi
fi
if [ -z "${INDRIVE_VENV:-}" ]; then
  if [ -x "$HOME/.cache/indrive-venv/bin/python" ]; then
    INDRIVE_VENV="$HOME/.cache/indrive-venv"
  else
    INDRIVE_VENV="$repo/.venv"
  fi
fi
export INDRIVE_VENV
if ! "$INDRIVE_VENV/bin/python" -c "import torch" >/dev/null 2>&1; then
  echo "indrive: creating $INDRIVE_VENV with torch==2.13.0 (about 4.7 GB, once)" >&2
  python3 -m venv "$INDRIVE_VENV"
  "$INDRIVE_VENV/bin/pip" install --quiet --disable-pip-version-check torch==2.13.0
fi
export PATH="$INDRIVE_VENV/bin:$PATH"
export LIBTORCH_USE_PYTORCH=1

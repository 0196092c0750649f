# Sourced by the README's commands (scripts/main, scripts/test): makes libtorch
# available to tch (the `laplass` crate's neural-network backend) with no manual step.
#
# - A user's own libtorch wins: if LIBTORCH is set, it is used as it is.
# - Otherwise PyTorch 2.13.0 (the version tch 0.26 is built against) is installed once
#   from PyPI into a virtual environment in the user's cache, outside the clone
#   (LAPLASS_CACHE, default ~/.cache/laplass), and tch links against it through
#   LIBTORCH_USE_PYTORCH=1. The download is about 4.7 GB, once; later runs reuse it.
#   The wheel carries CUDA libraries: libtorch uses a GPU when it finds one and the
#   CPU otherwise, with no change to the code.
# - Either way the torch libraries are put on LD_LIBRARY_PATH for this shell, and their
#   directory is exported as LAPLASS_TORCH_LIB, which the build records as the binaries' run
#   path (build/torch_rpath.rs): a built binary runs later without either.

laplass_torch_version="2.13.0"

if [ -n "${LIBTORCH:-}" ]; then
    if [ ! -d "$LIBTORCH/lib" ]; then
        echo "error: LIBTORCH=$LIBTORCH has no lib/ folder; point it at an unpacked libtorch $laplass_torch_version, or unset it to let this script install one" >&2
        return 1 2>/dev/null || exit 1
    fi
    export LAPLASS_TORCH_LIB="$LIBTORCH/lib"
    export LD_LIBRARY_PATH="$LIBTORCH/lib${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"
else
    laplass_cache="${LAPLASS_CACHE:-${XDG_CACHE_HOME:-$HOME/.cache}/laplass}"
    laplass_venv="$laplass_cache/torch-$laplass_torch_version"
    # The marker is written only after a complete install, so an interrupted download
    # is redone rather than half-used.
    if [ ! -f "$laplass_venv/.laplass-complete" ]; then
        echo "setting up libtorch: installing torch==$laplass_torch_version from PyPI into $laplass_venv (once, about 4.7 GB)" >&2
        rm -rf "$laplass_venv"
        mkdir -p "$laplass_cache"
        python3 -m venv "$laplass_venv" &&
            "$laplass_venv/bin/python" -m pip install --quiet --disable-pip-version-check "torch==$laplass_torch_version" &&
            touch "$laplass_venv/.laplass-complete" || {
            echo "error: could not install torch==$laplass_torch_version from PyPI into $laplass_venv; check that PyPI is reachable and the disk has 5 GB free, or set LIBTORCH to an unpacked libtorch $laplass_torch_version" >&2
            return 1 2>/dev/null || exit 1
        }
    fi
    export PATH="$laplass_venv/bin:$PATH"
    export LIBTORCH_USE_PYTORCH=1
    laplass_torch_lib="$("$laplass_venv/bin/python" -W ignore -c 'import os, torch; print(os.path.join(os.path.dirname(torch.__file__), "lib"))')"
    export LAPLASS_TORCH_LIB="$laplass_torch_lib"
    export LD_LIBRARY_PATH="$laplass_torch_lib${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"
fi

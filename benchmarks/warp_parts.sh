#!/usr/bin/env bash
# warp-lang for the device (issue 24, item 1: physics="warp"), which lacks it and whose calls carry
# at most 64 MiB with the working tree: the device's mujoco-mjx 3.17.0 needs warp-lang==1.18.0,
# a 148.8 MB wheel. Its package without the CPU compiler (warp/bin/warp-clang.so, 67 MB; Warp
# disables its CPU device without it, the GPU needs only warp.so), examples and tests, as one
# xz archive (79 MB) cut into parts of 38 MiB that travel one per call, on one warm machine.
#
#   here:    bash benchmarks/warp_parts.sh split         # -> .warp_parts/part.aa, part.ab, SHA256
#            for each part P in turn:
#              rm -rf .warp && mkdir .warp && cp .warp_parts/SHA256 .warp_parts/P .warp/
#              device call, carry [".warp"] only: bash benchmarks/warp_parts.sh stash
#   device:  the next call (carry [".whl", ".commit"], the wheel install first):
#            bash benchmarks/warp_parts.sh install && <the jobs>   # into /tmp/site
# A session's Warp kernel cache (gpu_session.sh brings it back as warp-cache.tgz) travels as a
# part does, in .warp/ beside one; install unpacks it into WARP_CACHE_PATH (default
# /root/warp-cache, gpu_session.sh's), so the next machine's first warp run compiles no kernels.
# (the calls back to back: the machine and its disk go back 30 s after a call ends)
set -euo pipefail
VERSION=1.18.0
STASH=${WARP_STASH:-/root/warp_parts}
SITE=${WARP_SITE:-/tmp/site}
case "${1:-}" in
  split)
    root=$(git rev-parse --show-toplevel)
    for d in .warp .warp_parts; do
      grep -qx "/$d/" "$root/.git/info/exclude" 2>/dev/null || echo "/$d/" >> "$root/.git/info/exclude"
    done
    tmp=$(mktemp -d)
    python3 -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 \
      --platform manylinux_2_28_x86_64 -d "$tmp" "warp-lang==$VERSION"
    (cd "$tmp" && python3 -m zipfile -e warp_lang-*.whl unpacked)
    rm -rf "$root/.warp_parts" && mkdir "$root/.warp_parts"
    (cd "$tmp/unpacked" && tar cf - --exclude=warp/bin/warp-clang.so --exclude=warp/examples \
        --exclude=warp/tests --exclude=__pycache__ warp "warp_lang-$VERSION.dist-info") \
      | xz -9 -T0 > "$tmp/warp.tar.xz"
    (cd "$tmp" && sha256sum warp.tar.xz | cut -d' ' -f1) > "$root/.warp_parts/SHA256"
    split -b 38M "$tmp/warp.tar.xz" "$root/.warp_parts/part."
    rm -rf "$tmp"
    ls -l "$root/.warp_parts"
    ;;
  stash)
    mkdir -p "$STASH"
    cp .warp/* "$STASH/"
    ls -l "$STASH"
    ;;
  install)
    want=$(cat "$STASH/SHA256")
    got=$(cat "$STASH"/part.* | sha256sum | cut -d' ' -f1)
    [ "$got" = "$want" ] || { echo "warp_parts.sh: the parts in $STASH ($(ls "$STASH" | tr '\n' ' '))" \
      "do not make the archive (sha256 $got, want $want): stash every part first" >&2; exit 1; }
    mkdir -p "$SITE"
    cat "$STASH"/part.* | xz -d | tar xf - -C "$SITE"
    PYTHONPATH="$SITE${PYTHONPATH:+:$PYTHONPATH}" python3 -c \
      "import warp; print('warp_parts.sh: warp', warp.__version__, 'in $SITE')"
    if [ -f "$STASH/warp-cache.tgz" ]; then
      cache=${WARP_CACHE_PATH:-/root/warp-cache}
      mkdir -p "$cache" && tar xzf "$STASH/warp-cache.tgz" -C "$cache"
      echo "warp_parts.sh: Warp's kernel cache in $cache ($(du -sh "$cache" | cut -f1))"
    fi
    ;;
  *)
    echo "usage: bash benchmarks/warp_parts.sh split|stash|install" >&2
    exit 2
    ;;
esac

#!/usr/bin/env bash
# The compiled reward kernels (torch.compile, env.compile_rewards auto) across GPU machines: each new process
# pays the compile in its first env step, 24 s with an empty inductor cache and 6-7 s with a warm one (H100,
# twenty-fifth session). The kit carries Warp's kernel cache but not inductor's; this carries that one too.
#
#   bash benchmarks/inductor_cache.sh save      # on the GPU machine, at the end of a call: $OUT/inductorcache.tar.xz
#   bash benchmarks/inductor_cache.sh restore   # on the GPU machine, after the kit's setup (a no-op without the file)
#
# Here, copy the returned file to .gpukit/cache/ and carry ".gpukit/cache" in the call that restores it.
# INDUCTOR_CACHE_FILE overrides where restore looks (default .gpukit/cache/inductorcache.tar.xz).
set -euo pipefail
dir=${TORCHINDUCTOR_CACHE_DIR:-/tmp/torchinductor_$(id -un)}
file=${INDUCTOR_CACHE_FILE:-.gpukit/cache/inductorcache.tar.xz}
case ${1:-} in
  save)
    [[ -n ${OUT:-} ]] || { echo "inductor_cache: \$OUT is not set" >&2; exit 1; }
    [[ -d $dir ]] || { echo "inductor_cache: no inductor cache at $dir" >&2; exit 1; }
    tar -C "$dir" -cf - . | xz -T0 -3 >"$OUT/inductorcache.tar.xz.tmp"
    mv "$OUT/inductorcache.tar.xz.tmp" "$OUT/inductorcache.tar.xz"
    ls -la "$OUT/inductorcache.tar.xz" ;;
  restore)
    if [[ -f $file ]]; then
      mkdir -p "$dir"
      xz -dc "$file" | tar -C "$dir" -xf -
      echo "inductor_cache: restored into $dir"
    else
      echo "inductor_cache: no $file, nothing restored"
    fi ;;
  *) echo "usage: bash benchmarks/inductor_cache.sh save|restore" >&2; exit 2 ;;
esac

#!/usr/bin/env bash
# Mitsuba 3.9 / Dr.Jit 1.5 run on the CPU through LLVM >= 17 (older ones abort with
# "LLVM ERROR: Cannot select ... fminimum").  Find one; install Debian's libllvm19 when we can
# (root with apt-get); otherwise say how, and the renderer falls back to the slow scalar variant.
set -u
found=""
if [ -n "${DRJIT_LIBLLVM_PATH:-}" ] && [ -f "$DRJIT_LIBLLVM_PATH" ]; then
  found="$DRJIT_LIBLLVM_PATH"
fi
for v in 22 21 20 19 18 17; do
  [ -n "$found" ] && break
  for d in /usr/lib/x86_64-linux-gnu /usr/lib/aarch64-linux-gnu /usr/lib /usr/lib64 /usr/local/lib \
           /usr/lib/llvm-$v/lib /opt/homebrew/opt/llvm/lib; do
    for f in "$d/libLLVM-$v.so" "$d/libLLVM.so.$v.1" "$d/libLLVM-$v.so.1" "$d/libLLVM.so.$v"; do
      if [ -f "$f" ]; then found="$f"; break 2; fi
    done
  done
done
if [ -n "$found" ]; then
  echo "LLVM for Dr.Jit: $found"
  exit 0
fi
if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null 2>&1; then
  echo "No LLVM >= 17 found: installing Debian's libllvm19 (needed by Mitsuba's CPU renderer)..."
  (apt-get install -y -qq libllvm19 >/dev/null 2>&1 || { apt-get update -qq >/dev/null 2>&1 && apt-get install -y -qq libllvm19 >/dev/null 2>&1; }) \
    && { echo "installed libllvm19"; exit 0; }
  echo "warning: could not install libllvm19; rendering will fall back to the slow scalar variant" >&2
  exit 0
fi
echo "warning: no LLVM >= 17 found. Mitsuba's fast CPU renderer needs it:" >&2
echo "  sudo apt-get install libllvm19    (or set DRJIT_LIBLLVM_PATH to a libLLVM.so >= 17)" >&2
echo "Rendering will fall back to the slow scalar variant until then." >&2
exit 0

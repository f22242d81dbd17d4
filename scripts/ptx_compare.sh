#!/usr/bin/env bash
# Do two commits' CUDA kernels do the same floating-point arithmetic? No GPU needed: compiles
# cpp/src/cuda/cuda_backend.cu of each commit to PTX for sm_90 (the package build's flags)
# and compares, kernel by kernel, the sequence of floating-point instructions (fma, add,
# sub, mul, div, sqrt, rsqrt, min, max, abs, neg, compares, selects and conversions of
# f32/f64) with their rounding modes and operands: literal constants kept, float registers
# renamed in order of first use (so the data flow between float values is compared), integer
# registers and predicates anonymous, the two factors of fma and mul (terms of add, min, max)
# unordered (IEEE: a*b is b*a exactly); integer code and loads/stores are left out. Equal
# sequences mean the same float operations on the same constants, in the same order, on
# values that flow alike (what is loaded from where is not compared).
# Usage: bash scripts/ptx_compare.sh OLD [NEW (default HEAD)]
set -euo pipefail
old=${1:?usage: ptx_compare.sh OLD [NEW]}; new=${2:-HEAD}
root=$(cd "$(dirname "$0")/.." && pwd)
tmp=$(mktemp -d); trap 'rm -rf "$tmp"' EXIT
for rev in "$old" "$new"; do
  dir="$tmp/$(git -C "$root" rev-parse --short "$rev")"
  mkdir -p "$dir" && git -C "$root" archive "$rev" cpp | tar x -C "$dir"
  nvcc -I"$dir/cpp/include" -I"$dir/cpp/src" -O3 -DNDEBUG -arch=sm_90 --extended-lambda \
    --expt-relaxed-constexpr -std=c++17 -ptx "$dir/cpp/src/cuda/cuda_backend.cu" -o "$dir/k.ptx"
done
python3 - "$tmp/$(git -C "$root" rev-parse --short "$old")/k.ptx" \
  "$tmp/$(git -C "$root" rev-parse --short "$new")/k.ptx" <<'PY'
import re, subprocess, sys

FLOAT = re.compile(r"^\s*(?:@!?%p\d+\s+)?((?:fma|add|sub|mul|div|sqrt|rsqrt|rcp|min|max|abs|neg|"
                   r"setp|selp|cvt|ex2|lg2|sin|cos)\.[\w.]*f(?:32|64)[\w.]*)")

def kernels(path):
    """Per kernel: its float instructions with their operands, the float registers renamed
    in order of first use (f0, f1, ...), integer registers and predicates as R and P, so
    literal constants and the data flow between float values are compared too."""
    out, name, ops, regs = {}, None, [], {}

    def rename(m):
        return regs.setdefault(m.group(0), f"f{len(regs)}")

    for line in open(path):
        m = re.match(r"(?:\.visible |\.weak )?\.entry (\S+?)\(", line)
        if m:  # a kernel; the anonymous namespace's per-compile hash left out of its name
            name = re.sub(r"_GLOBAL__N__\w+?_cu_[0-9a-f]+", "_GLOBAL__N_", m.group(1))
            ops, regs = [], {}
            out[name] = ops
            continue
        if name and (m := FLOAT.match(line)):
            args = line[m.end():].split(";")[0]
            args = re.sub(r"%fd?\d+", rename, args)
            args = re.sub(r"%rd?\d+", "R", re.sub(r"%p\d+", "P", args))
            operands = [a.strip() for a in args.split(",")]
            if m.group(1).split(".")[0] in ("fma", "add", "mul", "min", "max"):
                operands[1:3] = sorted(operands[1:3])  # a*b+c is b*a+c, bit for bit
            ops.append(m.group(1) + " " + ", ".join(operands))
    return out

def short(name):
    d = subprocess.run(["c++filt", name], capture_output=True, text=True).stdout.strip()
    return d if len(d) < 110 else d[:107] + "..."

a, b = kernels(sys.argv[1]), kernels(sys.argv[2])
same = [k for k in a if k in b and a[k] == b[k]]
diff = [k for k in a if k in b and a[k] != b[k]]
print(f"kernels: {len(a)} old, {len(b)} new; same floating-point sequence: {len(same)}; "
      f"different: {len(diff)}; only old: {len(set(a) - set(b))}; only new: {len(set(b) - set(a))}")
for k in diff:
    print(f"  differs ({len(a[k])} -> {len(b[k])} float ops): {short(k)}")
for k in sorted(set(a) ^ set(b)):
    print(f"  only {'old' if k in a else 'new'} ({len((a if k in a else b)[k])} float ops): {short(k)}")
sys.exit(0 if not diff and set(a) == set(b) else 1)
PY

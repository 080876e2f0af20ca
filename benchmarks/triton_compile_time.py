"""How long Triton takes to compile the Pallas replay kernels, measured without a GPU.

    # 1. in the project's environment: lower the kernels for cuda, write their Triton IR
    SSPDQN_PALLAS_GATHER=tile python benchmarks/triton_compile_time.py dump --capacity 10000 --out DIR
    # 2. in an environment with the `triton` package (pip install triton): compile each for sm_90
    python benchmarks/triton_compile_time.py compile DIR/*.ttir [--warps 1]

Step 1 captures the module Pallas hands to XLA's Triton pipeline (a private jax hook: jax 0.10 here); step
2 runs Triton's own compiler on it (TTIR -> TTGIR -> LLVM -> PTX -> cubin) for an H100 target, which needs
no GPU. The compiler is not XLA's copy of Triton, so the times are a proxy: they rank kernel variants
(session 7: the "lane" kernels spent ~97 % of their compile time in Triton's coalescing pass).
"""

import argparse
import os
import pathlib
import sys
import time


def dump(args):
    import jax
    import jax.numpy as jnp
    from jax import export
    from jax._src.pallas.triton import pallas_call_registration as reg

    from sspdqn_jax import replay

    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    orig = reg.lowering.lower_jaxpr_to_triton_module
    mode = os.environ.get("SSPDQN_PALLAS_GATHER", "grid")

    def grab(*a, **k):
        res = orig(*a, **k)
        asm = res.module.operation.get_asm(enable_debug_info=False)
        name = asm.split("tt.func public @")[1].split("(")[0]
        path = out / f"{name}_{args.capacity}_{mode}.ttir"
        path.write_text(asm)
        print(f"{path}: {asm.count('= tt.load')} loads, {len(asm) // 1000} kB")
        return res

    reg.lowering.lower_jaxpr_to_triton_module = grab
    jax.default_backend = lambda: "gpu"  # so replay's dispatch takes the Pallas branch while lowering
    rp = replay.PRESETS["ss_per"]
    state = replay.init({"obs": jnp.zeros((3,))}, args.capacity)

    def step(key, st):
        ix, w, t = replay._draw_kernel(key, st, rp, args.batch, backend="cuda")
        return replay._update_kernel(st, ix, w, t, rp, backend="cuda").block_mass

    checks = [export.DisabledSafetyCheck.custom_call("__gpu$xla.gpu.triton")]
    export.export(jax.jit(step), platforms=["cuda"], disabled_checks=checks)(jax.random.key(0), state)


def compile_(args):
    os.environ.setdefault("TRITON_DEFAULT_FP_FUSION", "0")
    os.environ.setdefault("TRITON_ALWAYS_COMPILE", "1")  # no cache hits: every file is compiled and timed
    import triton
    from triton.backends.compiler import GPUTarget

    for f in args.files:
        t0 = time.perf_counter()
        k = triton.compile(
            f, target=GPUTarget("cuda", 90, 32), options={"num_warps": args.warps, "num_stages": 1}
        )
        dt = time.perf_counter() - t0
        ptx = k.asm["ptx"]
        print(f"{pathlib.Path(f).name}: {dt:.1f} s (triton {triton.__version__}, sm_90, {args.warps} warps), "
              f"PTX {len(ptx) // 1000} kB, {ptx.count('ld.global')} ld.global, {ptx.count('bar.sync')} bar.sync",
              flush=True)  # fmt: skip


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    d = sub.add_parser("dump")
    d.add_argument("--capacity", type=int, default=10_000)
    d.add_argument("--batch", type=int, default=64)
    d.add_argument("--out", default="ttir_out")
    c = sub.add_parser("compile")
    c.add_argument("files", nargs="+")
    c.add_argument("--warps", type=int, default=1)
    args = ap.parse_args(argv)
    dump(args) if args.cmd == "dump" else compile_(args)


if __name__ == "__main__":
    sys.exit(main())

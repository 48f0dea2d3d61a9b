"""Compile the tiled frame kernel's variants for sm_90 here (NVRTC, no GPU needed) and report the
compiler's resources: registers, stack frame, shared memory, and the blocks per SM they allow.

    python benchmarks/tiled_cubin_report.py [--particles 432] [--controllers 0] [--arch 90]

Reads the cubin's ``.nv.info`` attributes (EIATTR_REGCOUNT 0x2f, EIATTR_FRAME_SIZE 0x11) and the
kernel's dynamic shared memory from Warp's ``.meta`` file. Occupancy uses the Hopper limits:
65,536 registers (allocated per warp in units of 256), 2,048 threads, 32 blocks and 227 KB of
shared memory per SM (1 KB reserved per block).
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import struct
import tempfile

import warp as wp

VARIANTS = [  # name, row width, launch bounds, split, block_dim (for 432 particles)
    ("default", 7, None, 1, 448), ("w6", 6, None, 1, 448), ("lb3", 7, (448, 3), 1, 448),
    ("bd224", 7, None, 1, 224), ("bd512", 7, None, 1, 512), ("split2", 7, (896, 1), 2, 896),
]


def cubin_resources(path: str) -> dict:
    """{'registers', 'frame_bytes', 'static_smem'} of the (single) kernel in a cubin."""
    data = open(path, "rb").read()
    shoff = struct.unpack_from("<Q", data, 0x28)[0]
    entsize, count, strndx = struct.unpack_from("<HHH", data, 0x3A)
    sections = [struct.unpack_from("<IIQQQQIIQQ", data, shoff + i * entsize) for i in range(count)]
    names = sections[strndx][4]

    def name(offset):
        return data[names + offset:data.index(b"\0", names + offset)].decode()

    out = {"registers": None, "frame_bytes": 0, "static_smem": 0}
    for sec in sections:
        sname, offset, size = name(sec[0]), sec[4], sec[5]
        if sname == ".nv.info":
            blob, o = data[offset:offset + size], 0
            while o < len(blob):
                fmt, attr = blob[o], blob[o + 1]
                if fmt == 0x04:  # EIFMT_SVAL: u16 size, then (u32 function, u32 value)
                    length = struct.unpack_from("<H", blob, o + 2)[0]
                    value = struct.unpack_from("<I", blob, o + 8)[0]
                    if attr == 0x2F:
                        out["registers"] = value
                    elif attr == 0x11:
                        out["frame_bytes"] = value
                    o += 4 + length
                else:
                    o += 4
        elif sname.startswith(".nv.shared.") and "reserved" not in sname:
            out["static_smem"] += size
    return out


def blocks_per_sm(registers: int, block_dim: int, smem: int) -> int:
    warps = -(-block_dim // 32)
    per_warp = -(-registers * 32 // 256) * 256
    return min(65536 // (per_warp * warps), 2048 // block_dim, 32, (232448 - 1024) // (smem + 1024))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--particles", type=int, default=432)
    ap.add_argument("--controllers", type=int, default=0)
    ap.add_argument("--arch", type=int, default=90)
    args = ap.parse_args(argv)
    wp.config.quiet = True
    wp.init()
    from physflow.kernels.warp import tiled

    print("| variant | block | registers | stack B | shared KB | blocks/SM (warps) |")
    print("| --- | --- | --- | --- | --- | --- |")
    for name, width, bounds, split, block_dim in VARIANTS:
        kernel = tiled.frame_kernel(args.particles, max(args.controllers, 1), width, bounds, split)
        kernel.module.options["block_dim"] = block_dim
        with tempfile.TemporaryDirectory() as d:
            wp.compile_aot_module(kernel.module, arch=args.arch, module_dir=d)
            res = cubin_resources(glob.glob(os.path.join(d, "*.cubin"))[0])
            meta = json.load(open(glob.glob(os.path.join(d, "*.meta"))[0]))
        smem = sum(v for k, v in meta.items() if k.endswith("smem_bytes")) + res["static_smem"]
        blocks = blocks_per_sm(res["registers"], block_dim, smem)
        print(f"| {name} | {block_dim} | {res['registers']} | {res['frame_bytes']} | {smem / 1024:.1f} | "
              f"{blocks} ({blocks * -(-block_dim // 32)}) |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

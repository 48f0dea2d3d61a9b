import os

# Keep Warp's kernel cache and output quiet and per-user; tests run on the CPU.
os.environ.setdefault("WARP_CACHE_PATH", os.path.expanduser("~/.cache/warp-physflow"))

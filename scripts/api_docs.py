"""Write physflow's API reference, HTML generated from the docstrings by pdoc (``make docs``).

    python scripts/api_docs.py [--out build/api]      # then open build/api/index.html

Every public module is rendered, including the sub-packages pdoc would skip on its own: those
installed from other folders (``kernels/``, ``tasks/``, ``robots/`` become ``physflow.kernels``,
``.tasks``, ``.robots``) and those a package's ``__all__`` does not list.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import warnings
from pathlib import Path

ROOTS = ("physflow", "physflow.kernels", "physflow.tasks", "physflow.robots")


def public_modules(roots=ROOTS) -> list[str]:
    """Dotted names of every module and package under ``roots``, without private (``_``) parts."""
    names = []
    for root in roots:
        package = importlib.import_module(root)
        names.append(root)
        for info in pkgutil.walk_packages(package.__path__, prefix=f"{root}."):
            if not any(part.startswith("_") for part in info.name.split(".")):
                names.append(info.name)
    return sorted(set(names))


def main(argv=None) -> Path:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="build/api", help="output folder (default: build/api)")
    args = ap.parse_args(argv)
    import pdoc.doc
    import pdoc.render

    from physflow.files import write_text_atomic

    out = Path(args.out)
    pdoc.render.configure(docformat="restructuredtext", footer_text="physflow API reference")
    with warnings.catch_warnings():
        # A lazily exported name (a package's __getattr__) does not resolve for pdoc; it is
        # documented in the module that defines it.
        warnings.filterwarnings("ignore", message=r"Found '.*' in .*__all__, but it does not resolve")
        # pdoc.pdoc() would walk each package itself, skipping what __all__ omits: render our list
        modules = {name: pdoc.doc.Module.from_name(name) for name in public_modules()}
        for name, module in modules.items():
            write_text_atomic(out / f"{name.replace('.', '/')}.html", pdoc.render.html_module(module, modules))
        write_text_atomic(out / "index.html", pdoc.render.html_index(modules))
        write_text_atomic(out / "search.js", pdoc.render.search_index(modules))
    print(f"wrote {out / 'index.html'}")
    return out


if __name__ == "__main__":
    main()

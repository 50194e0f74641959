"""The stages import one way (../shared/STYLE.md): spec -> sources -> manifest -> sampling / pairs -> tracker ->
evaluation -> demo -> cli. A module may import its own stage or lower ones, never a later stage."""

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "uoht_data"
# stage (first name under uoht_data) -> rank; helpers every stage may use are rank 0
RANKS = {
    "__init__": 0, "errors": 0, "_toml": 0, "_arrow": 0, "domain": 0, "layouts": 0, "images": 0, "workers": 0,
    "jpeg_region": 0, "jpeg_restart": 0, "jpeg_relayout": 0, "names": 0, "video": 0, "locking": 0, "_files": 0,
    "threads": 0,
    "spec": 1, "sources": 2, "manifest": 3, "store": 4, "sampling": 4, "pairs": 4, "mbpp": 4, "balance": 5,
    "tracker": 6, "evaluation": 7, "view": 8, "demo": 9,
}


def _stage(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def test_no_module_imports_a_later_stage() -> None:
    upward = []
    for path in PACKAGE.rglob("*.py"):
        module = ".".join(("uoht_data", *path.relative_to(PACKAGE).with_suffix("").parts))
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            names = [node.module] if isinstance(node, ast.ImportFrom) and node.module else (
                [a.name for a in node.names] if isinstance(node, ast.Import) else [])
            for name in names:
                if name.startswith("uoht_data") and RANKS[_stage(name)] > RANKS[_stage(module)]:
                    upward.append(f"{module} imports {name}")
    assert not upward, upward
    assert {_stage(".".join(("uoht_data", p.stem if p.is_file() else p.name))) for p in PACKAGE.iterdir()
            if p.suffix == ".py" or (p.is_dir() and (p / "__init__.py").exists())} <= set(RANKS)

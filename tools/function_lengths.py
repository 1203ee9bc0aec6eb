"""The longest functions under a folder (lines from ``def`` to the function's last line, decorators excluded).

python tools/function_lengths.py services            # the 10 longest
python tools/function_lengths.py services -n 3 --nested   # nested functions counted on their own too
"""

from __future__ import annotations

import argparse
import ast
from pathlib import Path


def functions(root: Path, nested: bool = False):
    """(lines, 'path:line name') for every function (top-level and methods; nested ones with ``nested``)."""
    for path in sorted(root.rglob("*.py")):
        if "harvest/v1" in path.as_posix():  # generated protobuf code
            continue
        tree = ast.parse(path.read_text(), str(path))
        stack: list[tuple[ast.AST, str]] = [(tree, "")]
        while stack:
            node, prefix = stack.pop()
            for child in ast.iter_child_nodes(node):
                if isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef):
                    name = f"{prefix}{child.name}"
                    yield child.end_lineno - child.lineno + 1, f"{path}:{child.lineno} {name}"
                    if nested:
                        stack.append((child, name + "."))
                elif isinstance(child, ast.ClassDef):
                    stack.append((child, f"{prefix}{child.name}."))
                elif not isinstance(child, ast.Lambda):
                    stack.append((child, prefix))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("root", type=Path, nargs="?", default=Path("services"))
    p.add_argument("-n", type=int, default=10)
    p.add_argument("--nested", action="store_true")
    args = p.parse_args()
    for lines, where in sorted(functions(args.root, args.nested), reverse=True)[: args.n]:
        print(f"{lines:5d}  {where}")


if __name__ == "__main__":
    main()

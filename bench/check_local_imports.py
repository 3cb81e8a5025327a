"""Checks that every name a bench script imports from another bench script
exists there: `make test` runs the cross-checks, but most bench scripts only
run by hand, and a renamed function would leave a script failing at its
import unnoticed. Static (the scripts are parsed, not run), so it
needs none of their packages.

    python3 bench/check_local_imports.py
"""

import ast
import os
import sys

BENCH = os.path.dirname(os.path.abspath(__file__))


def defined_names(tree):
    """The names a module defines at its top level."""
    names = set()
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names.add(node.name)
        elif isinstance(node, ast.Assign):
            names.update(target.id for target in node.targets if isinstance(target, ast.Name))
        elif isinstance(node, (ast.AnnAssign, ast.AugAssign)) and isinstance(node.target, ast.Name):
            names.add(node.target.id)
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            names.update((alias.asname or alias.name).split(".")[0] for alias in node.names)
    return names


def main():
    scripts = {name[:-3]: os.path.join(BENCH, name) for name in sorted(os.listdir(BENCH)) if name.endswith(".py")}
    trees = {}
    for module, path in scripts.items():
        with open(path) as f:
            trees[module] = ast.parse(f.read(), filename=path)
    defined = {module: defined_names(tree) for module, tree in trees.items()}
    problems = []
    for module, tree in trees.items():
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module in trees and node.level == 0:
                missing = [alias.name for alias in node.names if alias.name not in defined[node.module]]
                problems += [f"bench/{module}.py:{node.lineno}: bench/{node.module}.py defines no {name}"
                             for name in missing]
    for problem in problems:
        print(problem)
    if problems:
        sys.exit(1)
    print(f"{len(trees)} bench scripts: every name imported from another bench script is defined there")


if __name__ == "__main__":
    main()

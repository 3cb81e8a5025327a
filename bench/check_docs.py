"""Checks that the project's files speak to their readers now: issue numbers
and accounts of past work appear only in CHANGELOG.md, links between the
documents resolve, and the README stays a front door. `make test` runs it.

    python3 bench/check_docs.py
"""

import os
import re
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
HISTORY = "CHANGELOG.md"
README_MAX_LINES = 210
TEXT_SUFFIXES = (".md", ".rs", ".py", ".sh", ".toml", ".c", ".cff", ".yml", ".txt")
TEXT_NAMES = ("Makefile", "run")
# A reference to an issue: a hash and one to three digits, alone or before
# "'s"; not a colour (six hex digits), an anchor or Rust's attributes.
ISSUE = re.compile(r"(?<![\w&/#])#[0-9]{1,3}(?![0-9a-fA-F\w])")
# Words that tell when, or in which round of work, something was done; the
# sitting of work is spelled "sessi[o]n" so that this pattern does not read
# as an account of one.
ORDINALS = ("first second third fourth fifth sixth seventh eighth ninth tenth eleventh twelfth thirteenth "
            "fourteenth fifteenth sixteenth seventeenth eighteenth nineteenth twentieth").split()
PAST_WORK = re.compile(
    rf"\b(?:sessi[o]ns?|rounds? of (?:past )?work|(?:{'|'.join(ORDINALS)}) (?:round|pass|sessi[o]n)\w*)\b",
    re.IGNORECASE,
)
LINK = re.compile(r"\]\(([^)\s]+)\)")


def project_files():
    """The files git tracks or would track (untracked, not ignored); in a copy
    without git (an unpacked archive), every file but target/ and out/."""
    try:
        listed = subprocess.run(
            ["git", "ls-files", "--cached", "--others", "--exclude-standard", "-z"],
            cwd=ROOT, check=True, capture_output=True,
        ).stdout.decode().split("\0")
    except (OSError, subprocess.CalledProcessError):
        listed = []
        for folder, subfolders, names in os.walk(ROOT):
            subfolders[:] = [d for d in subfolders if not d.startswith(".") and d not in ("target", "out")]
            listed += [os.path.relpath(os.path.join(folder, name), ROOT) for name in names]
    return sorted(path for path in listed if path and os.path.isfile(os.path.join(ROOT, path)))


def is_text(path):
    name = os.path.basename(path)
    return name.endswith(TEXT_SUFFIXES) or name in TEXT_NAMES


def history_problems(path, text):
    """Lines of `path` that name an issue or a past round of work."""
    # Generated reports and data are what their run wrote; a folder's README is prose.
    generated = path.startswith(("results/", "scenes/")) and not path.endswith("README.md")
    if path in (HISTORY, "bench/check_docs.py") or generated or path.startswith("tests/fuzz-regressions"):
        return []
    problems = []
    for number, line in enumerate(text.splitlines(), 1):
        for pattern, what in ((ISSUE, "an issue number"), (PAST_WORK, "an account of past work")):
            match = pattern.search(line)
            if match:
                problems.append(f"{path}:{number}: {what} ({match.group(0)!r}) belongs in {HISTORY}")
    return problems


def link_problems(path, text):
    """Relative links of a Markdown file whose target does not exist."""
    problems = []
    for number, line in enumerate(text.splitlines(), 1):
        for target in LINK.findall(line):
            if re.match(r"[a-z]+:", target) or target.startswith("#"):
                continue
            resolved = os.path.normpath(os.path.join(ROOT, os.path.dirname(path), target.split("#")[0]))
            if not os.path.exists(resolved):
                problems.append(f"{path}:{number}: the link {target!r} leads nowhere")
    return problems


def main():
    problems = []
    for path in project_files():
        if not is_text(path):
            continue
        with open(os.path.join(ROOT, path), encoding="utf-8", errors="replace") as file:
            text = file.read()
        problems += history_problems(path, text)
        if path.endswith(".md"):
            problems += link_problems(path, text)
    with open(os.path.join(ROOT, "README.md"), encoding="utf-8") as file:
        lines = sum(1 for _ in file)
    if lines > README_MAX_LINES:
        problems.append(f"README.md: {lines} lines; the front door holds at most {README_MAX_LINES} (move the rest to docs/guide.md)")
    for problem in problems:
        print(problem)
    if problems:
        sys.exit(f"check_docs: {len(problems)} problems")
    print("check_docs: the documents name no issue or past round of work outside CHANGELOG.md, and their links resolve")


if __name__ == "__main__":
    main()

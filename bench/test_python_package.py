"""Builds sppkit's Python package (python/, a PyO3 extension, with maturin)
into a folder of its own, never into the user's environment, and runs its
tests (python/tests, pytest) against the command line's binary. Where
maturin or pytest is missing it skips with a message (`pip install -r
bench/requirements.txt`); where SPPKIT_NO_SKIPS is set, as in CI, that fails.

    python3 bench/test_python_package.py --sppkit target/release/sppkit [--site target/python-site]

With --site the package stays installed there, for
bench/check_doc_commands.py --python-package; a folder there is replaced
only if this script made it.
"""
import argparse
import glob
import os
import shutil
import subprocess
import sys
import tempfile

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from skips import skip  # noqa: E402

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# Marks a --site folder as this script's.
SITE_MARK = ".made-by-test-python-package"


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sppkit", required=True, help="the sppkit binary the tests compare against")
    parser.add_argument("--site", help="a folder to leave the package installed in (replaced)")
    args = parser.parse_args()
    maturin = shutil.which("maturin")
    try:
        import pytest  # noqa: F401
    except ImportError:
        pytest = None
    if maturin is None or pytest is None:
        missing = "maturin" if maturin is None else "pytest"
        return skip(f"the Python package's tests: {missing} is not installed (pip install -r bench/requirements.txt)")
    # Only a --site folder this script filled is replaced, never a user's.
    if args.site and os.path.exists(args.site) and not os.path.exists(os.path.join(args.site, SITE_MARK)):
        sys.exit(f"test_python_package: {args.site} exists and was not made by this script "
                 f"(it has no {SITE_MARK}); refusing to replace it")
    with tempfile.TemporaryDirectory() as work:
        subprocess.run([maturin, "build", "--release", "--locked", "--quiet", "-m", os.path.join(REPO, "python", "Cargo.toml"),
                        "-o", os.path.join(work, "wheels")], check=True)
        (wheel,) = glob.glob(os.path.join(work, "wheels", "*.whl"))
        site = os.path.abspath(args.site) if args.site else os.path.join(work, "site")
        if args.site and os.path.exists(site):
            shutil.rmtree(site)
        subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--disable-pip-version-check", "--no-deps",
                        "--target", site, wheel], check=True)
        open(os.path.join(site, SITE_MARK), "w").close()
        env = dict(os.environ, PYTHONPATH=site, SPPKIT=os.path.abspath(args.sppkit))
        tests = os.path.join(REPO, "python", "tests")
        sys.exit(subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", tests], env=env).returncode)


if __name__ == "__main__":
    main()

"""A check that cannot run says so; where it must run, it fails.

The Python side of the Rust tests' `testing` crate: CI installs everything
the checks need and sets SPPKIT_NO_SKIPS, so that a skip there fails, unless
SPPKIT_MACHINE_LACKS (read by CI from the machine) names what is missing.
"""
import os
import sys

NO_SKIPS = "SPPKIT_NO_SKIPS"
MACHINE_LACKS = "SPPKIT_MACHINE_LACKS"
SHARED_SCENES = "shared-scenes"


def skip(message, lack=None):
    """Prints that a check is skipped, or exits with status 1 where it must run.

    >>> os.environ.pop(NO_SKIPS, None) and None
    >>> skip("no numpy")
    skipped: no numpy
    """
    declared = [item.strip() for item in os.environ.get(MACHINE_LACKS, "").split(",")]
    if lack is not None and lack in declared:
        print(f"skipped ({MACHINE_LACKS} names {lack}): {message}")
    elif os.environ.get(NO_SKIPS):
        sys.exit(f"a check that must run here did not ({NO_SKIPS} is set): {message}")
    else:
        print(f"skipped: {message}")

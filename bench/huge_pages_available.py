"""Exits 0 where the kernel collapses memory into transparent huge pages on
request (madvise MADV_HUGEPAGE then MADV_COLLAPSE, as sppkit's renderer
asks), 1 where it does not: .ci/run reads from it whether the huge-page
check can run on this machine."""
import mmap
import sys

HUGE_PAGE = 2 << 20
MADV_COLLAPSE = 25  # Linux 6.1; not in Python's mmap module


def collapses():
    size = 8 * HUGE_PAGE
    region = mmap.mmap(-1, size, flags=mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS)
    region.write(b"\1" * size)
    try:
        region.madvise(mmap.MADV_HUGEPAGE)
        region.madvise(MADV_COLLAPSE)
    except (AttributeError, OSError):
        return False
    with open("/proc/self/smaps_rollup") as smaps:
        for line in smaps:
            if line.startswith("AnonHugePages:"):
                return int(line.split()[1]) > 0
    return False


if __name__ == "__main__":
    sys.exit(0 if collapses() else 1)

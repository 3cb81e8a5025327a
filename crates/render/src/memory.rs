//! How the data that rays read at random meets the memory system: on
//! transparent huge pages, and loaded ahead where the address is known
//! before the value is needed.
//!
//! A ray's loads (BVH nodes and leaves, the triangle it hit, texels) land
//! anywhere in hundreds of megabytes, so with 4 KiB pages most of them miss
//! the TLB as well as the cache: on Sponza, backing them with 2 MiB pages
//! renders 5-8% more paths a second (bench/README.md). Linux gives a
//! process huge pages only where it asks for them (`madvise` mode, the
//! common default), and only for memory not yet touched, while these buffers
//! are advised after they are filled; so the advice is followed by
//! `MADV_COLLAPSE`, which swaps the buffer's pages for huge ones at once.
//! The collapse would go ahead even where the system's policy is `never`,
//! which a site sets on purpose (latency, memory), so sppkit then asks for
//! nothing.

/// The size of a transparent huge page on x86-64, and of the common aarch64
/// kernels' (4 KiB base pages).
#[cfg(all(target_os = "linux", target_env = "gnu"))]
const HUGE_PAGE_BYTES: usize = 2 << 20;

/// Asks the kernel to back `items` with huge pages: every huge page the
/// slice overlaps, where it is at least one huge page long. Large buffers
/// sit wherever the allocator put them (often in its heap, between others),
/// and a 4 MiB texture at no 2 MiB boundary holds only one whole huge page;
/// so the pages at its ends are taken in as well, with the neighbours'
/// bytes in them: at most 2 MiB a side, no more than the slice itself. The
/// advice changes no memory's contents, whoever owns it, and parts of the
/// range that are not mapped are skipped. Where the system's policy is
/// `never`, or the kernel cannot collapse (Linux before 6.1, no huge page
/// free, THP disabled for the process, another system), nothing happens.
/// Returns whether the pages were collapsed.
pub fn prefer_huge_pages<T>(items: &[T]) -> bool {
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    {
        let _ = items;
        return false;
    }
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        let bytes = size_of_val(items);
        if bytes < HUGE_PAGE_BYTES || !system_allows_huge_pages() {
            return false;
        }
        let start = items.as_ptr() as usize;
        let first = start - start % HUGE_PAGE_BYTES;
        let last = (start + bytes).next_multiple_of(HUGE_PAGE_BYTES);
        let address = first as *mut libc::c_void;
        // SAFETY: madvise reads and writes no memory of the process, and
        // neither advice changes what any page holds: the kernel copies pages
        // into huge ones under its own locks, which concurrent readers and
        // writers wait on. Both calls may fail (no huge pages to be had, parts
        // of the range unmapped); the memory is then as it was, which is
        // correct, only slower.
        let collapsed = unsafe {
            libc::madvise(address, last - first, libc::MADV_HUGEPAGE);
            libc::madvise(address, last - first, libc::MADV_COLLAPSE) == 0
        };
        // The widened range reaches past the allocation's own mapping (a
        // large heap allocation is a mapping of its own, which begins and
        // ends inside a huge page): the whole huge pages inside the slice.
        let end = start + bytes;
        let (inner_first, inner_last) = (start.next_multiple_of(HUGE_PAGE_BYTES), end - end % HUGE_PAGE_BYTES);
        // SAFETY: as above; the range lies inside `items`.
        collapsed
            || (inner_last > inner_first
                && unsafe {
                    libc::madvise(inner_first as *mut libc::c_void, inner_last - inner_first, libc::MADV_COLLAPSE) == 0
                })
    }
}

/// Starts loading `item` into the caches a line at a time from its first
/// byte, so that the loads of several items overlap instead of each waiting
/// in turn: all of it for items aligned to a line (nodes, leaves) or lying
/// within one (texels).
#[inline(always)]
pub fn prefetch_lines<T>(item: &T) {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::{_MM_HINT_T0, _mm_prefetch};
        let start = std::ptr::from_ref(item).cast::<i8>();
        for offset in (0..size_of::<T>()).step_by(64) {
            // SAFETY: a prefetch is a hint that never faults, and the address
            // lies inside `item`.
            unsafe { _mm_prefetch::<_MM_HINT_T0>(start.wrapping_add(offset)) };
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = item;
}

/// The system's transparent-huge-page policy, the selected one in brackets:
/// `always [madvise] never`.
#[cfg(all(target_os = "linux", target_env = "gnu"))]
const THP_POLICY: &str = "/sys/kernel/mm/transparent_hugepage/enabled";

/// Whether the system's policy is other than `never`; read once.
#[cfg(all(target_os = "linux", target_env = "gnu"))]
fn system_allows_huge_pages() -> bool {
    static ALLOWS: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *ALLOWS.get_or_init(|| std::fs::read_to_string(THP_POLICY).is_ok_and(|policy| !policy.contains("[never]")))
}

#[cfg(all(test, target_os = "linux", target_env = "gnu"))]
mod tests {
    use super::*;

    /// Kilobytes of huge pages in the mappings that overlap `[start, end)`,
    /// from the kernel's own account of the process's memory.
    fn huge_kib_between(start: usize, end: usize) -> u64 {
        let smaps = std::fs::read_to_string("/proc/self/smaps").unwrap();
        let mut overlapping = false;
        let mut kib = 0;
        for line in smaps.lines() {
            let range = line.split_whitespace().next().and_then(|field| field.split_once('-'));
            if let Some((Ok(low), Ok(high))) =
                range.map(|(low, high)| (usize::from_str_radix(low, 16), usize::from_str_radix(high, 16)))
            {
                overlapping = low < end && start < high;
            } else if let Some(value) = line.strip_prefix("AnonHugePages:").filter(|_| overlapping) {
                kib += value.trim().trim_end_matches("kB").trim().parse::<u64>().unwrap();
            }
        }
        kib
    }

    #[test]
    fn a_collapsed_buffer_is_on_huge_pages_and_holds_what_it_held() {
        let values: Vec<u64> = (0..3 << 20).map(|i: u64| i.wrapping_mul(0x9E37_79B9_7F4A_7C15)).collect();
        let copy = values.clone();
        let (start, end) = (values.as_ptr() as usize, values.as_ptr() as usize + size_of_val(&values[..]));
        if !prefer_huge_pages(&values) {
            let mode = std::fs::read_to_string(THP_POLICY).unwrap_or_default();
            testing::skip_lacking(
                testing::HUGE_PAGES,
                &format!("the kernel collapsed no huge pages (transparent_hugepage: {})", mode.trim()),
            );
            return;
        }
        assert_eq!(values, copy);
        // 24 MiB holds at least eleven whole aligned huge pages.
        let kib = huge_kib_between(start, end);
        assert!(kib >= 11 * 2048, "{kib} KiB of huge pages under the buffer");
    }
}

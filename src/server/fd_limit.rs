//! The connection limit is kept under the open-file limit (`RLIMIT_NOFILE`), so that at the
//! limit connections are refused or idle ones closed by the server's own rule, rather than
//! `accept` failing for want of a descriptor, which is what let a flood of idle sockets keep
//! every new client out.

/// Descriptors kept for everything but connections: the database (its file, WAL and
/// shared-memory files on each pooled connection), the signing key, the listening sockets,
/// standard streams, and a connection being accepted and closed at the limit.
pub const FD_RESERVE: u64 = 256;

/// Raises the soft open-file limit to the hard one, as Go's runtime does at start-up (the soft
/// limit, often 1024, is there for programs using `select`, which this one does not), capped at
/// 2^20, the kernel's usual `nr_open`. Returns the soft limit in force afterwards, if known.
#[cfg(unix)]
pub fn raise_nofile() -> Option<u64> {
    let mut limit = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: getrlimit writes the struct it is given, which lives for the call.
    if unsafe { libc::getrlimit(libc::RLIMIT_NOFILE, &mut limit) } != 0 {
        return None;
    }
    let wanted = limit.rlim_max.min(1 << 20);
    if limit.rlim_cur < wanted {
        let raised = libc::rlimit {
            rlim_cur: wanted,
            rlim_max: limit.rlim_max,
        };
        // SAFETY: setrlimit reads the struct it is given, which lives for the call.
        if unsafe { libc::setrlimit(libc::RLIMIT_NOFILE, &raised) } == 0 {
            limit.rlim_cur = wanted;
        }
    }
    Some(limit.rlim_cur)
}

#[cfg(not(unix))]
pub fn raise_nofile() -> Option<u64> {
    None
}

/// The connection limit in force: `configured`, lowered if need be to leave [`FD_RESERVE`]
/// descriptors (or half of them, under a very low open-file limit) free.
pub fn connection_limit(configured: usize, nofile: Option<u64>) -> usize {
    let Some(nofile) = nofile else {
        return configured;
    };
    let room = nofile.saturating_sub(FD_RESERVE).max(nofile / 2).max(1);
    configured.min(usize::try_from(room).unwrap_or(usize::MAX))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_limit_leaves_room_under_the_open_file_limit() {
        assert_eq!(connection_limit(10_000, Some(1 << 20)), 10_000);
        assert_eq!(
            connection_limit(10_000, Some(4096)),
            4096 - FD_RESERVE as usize
        );
        assert_eq!(connection_limit(10_000, Some(300)), 150);
        assert_eq!(connection_limit(10_000, None), 10_000);
    }
}

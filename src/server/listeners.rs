//! Serving on several threads, each with its own single-threaded runtime and its own listening
//! socket on the same address (`SO_REUSEPORT`): the kernel spreads new connections over the
//! sockets, and a request is read, answered and written on one thread, with none of the
//! cross-thread wake-ups of a work-stealing runtime. That is nginx's model (a worker a core),
//! and on the device fetch it gives more requests a second and a shorter latency tail.
//!
//! The trade-off is that connections stay on the thread that accepted them; nothing CPU-bound
//! runs on these threads (ingest and fits run on the blocking pool), so a busy connection
//! delays the others on its thread by no more than a request's I/O.

use std::io;
use std::net::SocketAddr;
use tokio::net::{TcpListener, TcpSocket};

/// Listening sockets sharing one address, one for each serving thread.
pub struct ListenerGroup {
    pub addr: SocketAddr,
    /// Served on the caller's runtime.
    pub first: std::net::TcpListener,
    /// One more thread each.
    pub others: Vec<std::net::TcpListener>,
}

impl ListenerGroup {
    /// Binds `count` sockets (at least one) to `addr`. Port 0 picks a free port for all of them.
    ///
    /// With `SO_REUSEPORT` another process of the same user could bind the same port and
    /// silently take a share of the connections, so a fixed port is first bound alone, without
    /// the option: a port that is already in use, by anyone, fails here as it should.
    pub async fn bind(addr: SocketAddr, count: usize) -> io::Result<Self> {
        // Elsewhere a second socket on the address would fail to bind: one thread serves.
        #[cfg(not(unix))]
        let count = 1;
        if addr.port() != 0 {
            drop(std::net::TcpListener::bind(addr)?);
        }
        let first = listen(addr)?;
        let addr = first.local_addr()?;
        let others = (1..count.max(1))
            .map(|_| listen(addr)?.into_std())
            .collect::<io::Result<_>>()?;
        Ok(ListenerGroup {
            addr,
            first: first.into_std()?,
            others,
        })
    }
}

fn listen(addr: SocketAddr) -> io::Result<TcpListener> {
    let socket = if addr.is_ipv4() {
        TcpSocket::new_v4()?
    } else {
        TcpSocket::new_v6()?
    };
    socket.set_reuseaddr(true)?;
    #[cfg(unix)]
    socket.set_reuseport(true)?;
    socket.bind(addr)?;
    socket.listen(1024)
}

/// A runtime for one serving thread.
pub fn thread_runtime() -> io::Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn a_group_shares_one_free_port() {
        let group = ListenerGroup::bind("127.0.0.1:0".parse().unwrap(), 3)
            .await
            .unwrap();
        assert_ne!(group.addr.port(), 0);
        let expected = if cfg!(unix) { 3 } else { 1 };
        assert_eq!(1 + group.others.len(), expected);
        for listener in std::iter::once(&group.first).chain(&group.others) {
            assert_eq!(listener.local_addr().unwrap(), group.addr);
        }
    }

    #[tokio::test]
    async fn a_port_in_use_fails_whether_its_owner_shares_it_or_not() {
        let plain = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = plain.local_addr().unwrap();
        assert!(ListenerGroup::bind(addr, 2).await.is_err());

        // Another server's group (SO_REUSEPORT set on its sockets) is not joined either.
        let other = ListenerGroup::bind("127.0.0.1:0".parse().unwrap(), 2)
            .await
            .unwrap();
        let error = ListenerGroup::bind(other.addr, 2).await.err();
        assert_eq!(
            error.map(|e| e.kind()),
            Some(io::ErrorKind::AddrInUse),
            "joined another server's port"
        );
    }
}

//! `gyrocal probe`: a health check for container engines and service managers. It reads the
//! listening address the way `serve` does (`--listen` / `GYROCAL_LISTEN`), so a container's
//! health check follows whatever address the server was given, and GETs `/readyz` (or
//! `/healthz`) on it over loopback. Exit status 0 when the server answers 200, 1 otherwise.
//!
//! A plain blocking HTTP/1.1 GET on `std::net`: the probe needs one status line, and a client
//! library would add a runtime and a dependency to every health check. Every step is bounded:
//! one deadline (`--timeout-ms`) covers connect, write and read, and at most
//! [`STATUS_LINE_LIMIT`] bytes are read.

use super::CliError;
use clap::{Args, ValueEnum};
use std::io::{self, Read, Write};
use std::net::{IpAddr, Ipv4Addr, Ipv6Addr, SocketAddr, TcpStream};
use std::time::{Duration, Instant};

/// The most bytes read while looking for the end of the status line.
const STATUS_LINE_LIMIT: usize = 1024;

#[derive(Debug, Args)]
pub struct ProbeArgs {
    /// Address the server listens on, as given to `serve`; an unspecified address (0.0.0.0,
    /// [::]) is probed on loopback.
    #[arg(long, env = "GYROCAL_LISTEN", default_value = "127.0.0.1:8080")]
    pub listen: SocketAddr,
    /// What to check: `ready` (GET /readyz: the database answers) or `live` (GET /healthz).
    #[arg(long, value_enum, default_value_t = Check::Ready)]
    pub check: Check,
    /// Give up after this many milliseconds (connect, request and status line together).
    #[arg(long, default_value_t = 2000, value_parser = clap::value_parser!(u64).range(1..=60_000))]
    pub timeout_ms: u64,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum Check {
    Ready,
    Live,
}

impl Check {
    fn path(self) -> &'static str {
        match self {
            Check::Ready => "/readyz",
            Check::Live => "/healthz",
        }
    }
}

pub fn run(args: &ProbeArgs, mut out: impl Write) -> Result<(), CliError> {
    if args.listen.port() == 0 {
        return Err(CliError::Usage(format!(
            "cannot probe {}: port 0 means any free port",
            args.listen
        )));
    }
    let target = probe_target(args.listen);
    let url = format!("http://{target}{}", args.check.path());
    let deadline = Instant::now() + Duration::from_millis(args.timeout_ms);
    let status =
        get_status(target, args.check.path(), deadline).map_err(|source| CliError::Io {
            path: url.clone(),
            source,
        })?;
    if status != 200 {
        return Err(CliError::Io {
            path: url,
            source: io::Error::other(format!("answered status {status}, not 200")),
        });
    }
    writeln!(out, "{url}: 200").map_err(CliError::Output)
}

/// Where to connect: the listening address, with an unspecified IP replaced by loopback.
fn probe_target(listen: SocketAddr) -> SocketAddr {
    let ip = match listen.ip() {
        IpAddr::V4(ip) if ip.is_unspecified() => IpAddr::V4(Ipv4Addr::LOCALHOST),
        IpAddr::V6(ip) if ip.is_unspecified() => IpAddr::V6(Ipv6Addr::LOCALHOST),
        ip => ip,
    };
    SocketAddr::new(ip, listen.port())
}

/// Time left before `deadline`, or a timeout error once it has passed.
fn remaining(deadline: Instant) -> io::Result<Duration> {
    deadline
        .checked_duration_since(Instant::now())
        .filter(|d| !d.is_zero())
        .ok_or_else(|| io::Error::new(io::ErrorKind::TimedOut, "timed out"))
}

/// Sends `GET path` and returns the status code of the response's status line.
fn get_status(target: SocketAddr, path: &str, deadline: Instant) -> io::Result<u16> {
    let mut stream = TcpStream::connect_timeout(&target, remaining(deadline)?)?;
    stream.set_write_timeout(Some(remaining(deadline)?))?;
    let request = format!(
        "GET {path} HTTP/1.1\r\nHost: {target}\r\nUser-Agent: gyrocal-probe\r\n\
         Connection: close\r\n\r\n"
    );
    stream.write_all(request.as_bytes())?;
    let mut head = Vec::with_capacity(128);
    let mut chunk = [0u8; 256];
    let line_end = loop {
        if let Some(end) = head.windows(2).position(|w| w == b"\r\n") {
            break end;
        }
        if head.len() >= STATUS_LINE_LIMIT {
            return Err(invalid("no status line in the first 1024 bytes"));
        }
        stream.set_read_timeout(Some(remaining(deadline)?))?;
        let n = match stream.read(&mut chunk) {
            Ok(0) => return Err(invalid("the connection closed before a status line")),
            Ok(n) => n,
            Err(e) if e.kind() == io::ErrorKind::WouldBlock => {
                return Err(io::Error::new(io::ErrorKind::TimedOut, "timed out"));
            }
            Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
            Err(e) => return Err(e),
        };
        head.extend_from_slice(&chunk[..n]);
    };
    parse_status_line(&head[..line_end])
}

fn invalid(message: &str) -> io::Error {
    io::Error::new(io::ErrorKind::InvalidData, message.to_string())
}

/// `HTTP/1.x NNN reason` -> NNN.
fn parse_status_line(line: &[u8]) -> io::Result<u16> {
    let line = std::str::from_utf8(line).map_err(|_| invalid("the status line is not UTF-8"))?;
    let mut parts = line.splitn(3, ' ');
    let version = parts.next().unwrap_or_default();
    let code = parts.next().unwrap_or_default();
    if !version.starts_with("HTTP/1.") || code.len() != 3 {
        return Err(invalid("not an HTTP/1.x status line"));
    }
    code.parse::<u16>()
        .map_err(|_| invalid("not an HTTP/1.x status line"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_unspecified_listening_address_is_probed_on_loopback() {
        let t = |s: &str| probe_target(s.parse().unwrap()).to_string();
        assert_eq!(t("0.0.0.0:8080"), "127.0.0.1:8080");
        assert_eq!(t("[::]:18081"), "[::1]:18081");
        assert_eq!(t("10.1.2.3:9000"), "10.1.2.3:9000");
    }

    #[test]
    fn status_lines_parse_and_anything_else_is_refused() {
        assert_eq!(parse_status_line(b"HTTP/1.1 200 OK").unwrap(), 200);
        assert_eq!(parse_status_line(b"HTTP/1.0 503").unwrap(), 503);
        for bad in [
            &b"SSH-2.0-OpenSSH_9.2"[..],
            b"HTTP/1.1 20 OK",
            b"HTTP/1.1 2x0 OK",
            b"HTTP/2 200",
            b"",
            b"\xff\xfe",
        ] {
            assert!(parse_status_line(bad).is_err(), "{bad:?}");
        }
    }
}

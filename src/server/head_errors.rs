//! hyper answers a request head it refuses (too large, too many fields, malformed) on its own,
//! before any service sees it, with an empty body. Every error of this server is a problem
//! document, so the connection's socket ([`super::connection::Watched`]) replaces that answer,
//! recognised as bytes written while no request was dispatched, with one of these.
//!
//! A request target longer than the edge's limit but inside the head limit is answered `414` by
//! the application itself (`http::observability`), with the request id and a log line.

use super::ConnectionLimits;
use crate::http::Problem;
use crate::http::error::PROBLEM_JSON;
use std::io;
use std::pin::Pin;
use std::task::{Context, Poll};
use tokio::io::AsyncWrite;

/// hyper's fixed limit on the request target (`MAX_URI_LEN`), past which it answers 414.
const HYPER_URI_LIMIT: usize = u16::MAX as usize - 1;

/// A problem-document answer replacing hyper's, and how much of it has been written.
pub(super) struct Replacement {
    bytes: Vec<u8>,
    written: usize,
}

impl Replacement {
    /// The replacement of `first`, the first bytes hyper writes for an answer of its own, if
    /// it is one of the answers to a refused head; `head_bytes` were read of that head.
    pub(super) fn of(first: &[u8], head_bytes: u64, limits: &ConnectionLimits) -> Option<Self> {
        let status = first.strip_prefix(b"HTTP/1.")?.get(2..5)?;
        let (status, slug, title, detail) = match status {
            b"431" if head_bytes >= limits.max_header_bytes as u64 => (
                431,
                "header-fields-too-large",
                "Request header fields too large",
                format!(
                    "the request head (request line and header fields) is larger than the \
                     limit of {} bytes",
                    limits.max_header_bytes
                ),
            ),
            b"431" => (
                431,
                "header-fields-too-large",
                "Request header fields too large",
                format!(
                    "the request has more header fields than the limit of {}",
                    limits.max_headers
                ),
            ),
            b"414" => (
                414,
                "uri-too-long",
                "URI too long",
                format!("the request target is longer than {HYPER_URI_LIMIT} bytes"),
            ),
            b"400" => (
                400,
                "bad-request",
                "Bad request",
                "the request head is not valid HTTP/1.1 (a malformed request line or header \
                 field)"
                    .to_string(),
            ),
            _ => return None,
        };
        tracing::info!(status, detail = %detail, "request head refused");
        metrics::counter!("gyrocal_http_heads_refused_total", "status" => status.to_string())
            .increment(1);
        let problem = Problem {
            kind: format!("urn:gyrocal:problem:{slug}"),
            title: title.to_string(),
            status,
            detail,
            instance: None,
        };
        let body = serde_json::to_vec(&problem).unwrap_or_default();
        let reason = axum::http::StatusCode::from_u16(status)
            .ok()
            .and_then(|s| s.canonical_reason())
            .unwrap_or("");
        let mut bytes = format!(
            "HTTP/1.1 {status} {reason}\r\ncontent-type: {PROBLEM_JSON}\r\n\
             content-length: {}\r\nconnection: close\r\n\r\n",
            body.len()
        )
        .into_bytes();
        bytes.extend_from_slice(&body);
        Some(Replacement { bytes, written: 0 })
    }

    /// Writes what is left of it to `stream`.
    pub(super) fn poll_write<W: AsyncWrite>(
        &mut self,
        mut stream: Pin<&mut W>,
        cx: &mut Context<'_>,
    ) -> Poll<io::Result<()>> {
        while self.written < self.bytes.len() {
            let n = std::task::ready!(stream.as_mut().poll_write(cx, &self.bytes[self.written..]))?;
            if n == 0 {
                return Poll::Ready(Err(io::ErrorKind::WriteZero.into()));
            }
            self.written += n;
        }
        Poll::Ready(Ok(()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn body(r: &Replacement) -> serde_json::Value {
        let text = std::str::from_utf8(&r.bytes).unwrap();
        let (head, body) = text.split_once("\r\n\r\n").unwrap();
        assert!(
            head.contains("content-type: application/problem+json"),
            "{head}"
        );
        assert!(
            head.contains(&format!("content-length: {}", body.len())),
            "{head}"
        );
        serde_json::from_str(body).unwrap()
    }

    #[test]
    fn a_head_over_the_size_limit_and_one_with_too_many_fields_are_told_apart() {
        let limits = ConnectionLimits::default();
        let hyper = b"HTTP/1.1 431 Request Header Fields Too Large\r\ncontent-length: 0\r\n\r\n";
        let size = Replacement::of(hyper, limits.max_header_bytes as u64, &limits).unwrap();
        let size = body(&size);
        assert_eq!(size["status"], 431);
        assert!(
            size["detail"].as_str().unwrap().contains("32768 bytes"),
            "{size}"
        );
        let count = body(&Replacement::of(hyper, 2000, &limits).unwrap());
        assert!(count["detail"].as_str().unwrap().contains("100"), "{count}");
    }

    #[test]
    fn only_the_answers_to_refused_heads_are_replaced() {
        let limits = ConnectionLimits::default();
        assert!(Replacement::of(b"HTTP/1.1 200 OK\r\n", 0, &limits).is_none());
        assert!(Replacement::of(b"HTTP/1.1 4", 0, &limits).is_none());
        assert!(Replacement::of(b"garbage", 0, &limits).is_none());
        let bad = body(&Replacement::of(b"HTTP/1.1 400 Bad Request\r\n", 5, &limits).unwrap());
        assert_eq!(bad["type"], "urn:gyrocal:problem:bad-request");
    }
}

//! Request bodies that a handler refuses without reading (a bad query, a missing token, an
//! unknown serial) are read to their end anyway, in the background, so that the connection stays
//! usable. Otherwise the server closes a connection whose request it did not read, and a client
//! that is still sending the body, or that reuses the connection for its next request, gets a
//! broken pipe or a reset instead of the answer.
//!
//! Not drained, so that the server closes the connection as before:
//! - a request with `Expect: 100-continue`: reading its body would make hyper send
//!   `100 Continue` and invite the client to send what nobody will read, and a client that was
//!   refused may rightly never send it;
//! - a body declared larger than [`DRAIN_LIMIT`]; one without a declared length is read up to
//!   that much, for at most [`DRAIN_TIME`].

use axum::body::Body;
use axum::extract::Request;
use axum::http::header;
use bytes::Bytes;
use http_body::{Body as _, Frame, SizeHint};
use http_body_util::BodyExt;
use std::pin::Pin;
use std::task::{Context, Poll};
use std::time::Duration;

/// At most this much of an unread body is read and dropped (a standard session is 3 MB).
pub const DRAIN_LIMIT: u64 = 16 * 1024 * 1024;
/// And for at most this long.
pub const DRAIN_TIME: Duration = Duration::from_secs(10);

/// Wraps the body of a request that may have one and may be drained; others pass untouched.
pub fn drain_unread_body(req: Request) -> Request {
    let headers = req.headers();
    if headers.contains_key(header::EXPECT) {
        return req;
    }
    let drainable = match super::extract::declared_length(headers) {
        Some(length) => length > 0 && length <= DRAIN_LIMIT,
        None => headers.contains_key(header::TRANSFER_ENCODING),
    };
    if !drainable {
        return req;
    }
    req.map(|body| {
        Body::new(Draining {
            body: (!body.is_end_stream()).then_some(body),
        })
    })
}

/// The body until its end has been read; if it is dropped before, the rest is read by a task.
struct Draining {
    body: Option<Body>,
}

impl http_body::Body for Draining {
    type Data = Bytes;
    type Error = axum::Error;

    fn poll_frame(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
    ) -> Poll<Option<Result<Frame<Bytes>, axum::Error>>> {
        let Some(body) = self.body.as_mut() else {
            return Poll::Ready(None);
        };
        let frame = Pin::new(body).poll_frame(cx);
        if matches!(frame, Poll::Ready(None) | Poll::Ready(Some(Err(_)))) {
            self.body = None;
        }
        frame
    }

    fn is_end_stream(&self) -> bool {
        self.body
            .as_ref()
            .is_none_or(http_body::Body::is_end_stream)
    }

    fn size_hint(&self) -> SizeHint {
        self.body
            .as_ref()
            .map_or_else(|| SizeHint::with_exact(0), http_body::Body::size_hint)
    }
}

impl Drop for Draining {
    fn drop(&mut self) {
        let Some(body) = self.body.take() else { return };
        if body.is_end_stream() {
            return;
        }
        if let Ok(runtime) = tokio::runtime::Handle::try_current() {
            runtime.spawn(tokio::time::timeout(DRAIN_TIME, drain(body)));
        }
    }
}

async fn drain(mut body: Body) {
    let mut read = 0u64;
    while let Some(Ok(frame)) = body.frame().await {
        read += frame.data_ref().map_or(0, |d| d.len() as u64);
        if read > DRAIN_LIMIT {
            return;
        }
    }
}

//! tonic answers a request it cannot read before any handler runs: an oversize message
//! with OUT_OF_RANGE, an undecodable one with INTERNAL. This layer rewrites those
//! answers to what the API documents — RESOURCE_EXHAUSTED and INVALID_ARGUMENT — so a
//! client can tell its own bad input from a server fault. Handlers never answer
//! OUT_OF_RANGE or INTERNAL themselves, and the rewrite also checks tonic's message.

use std::task::{Context, Poll};
use tonic::Status;
use tonic::codegen::http;
use tower::{Layer, Service};

/// The status tonic's decoder gives for a message over the size limit.
const OVERSIZE_PREFIX: &str = "Error, decoded message length too large";
/// The status tonic-prost gives for bytes that are not the message.
const UNDECODABLE_PREFIX: &str = "failed to decode Protobuf message";

/// The documented status for a tonic decoder error, or `None` for any other status.
pub(crate) fn documented_decode_status(status: &Status) -> Option<Status> {
    let m = status.message();
    match status.code() {
        tonic::Code::OutOfRange if m.starts_with(OVERSIZE_PREFIX) => Some(
            Status::resource_exhausted(format!("request: too large ({m})")),
        ),
        tonic::Code::Internal if m.starts_with(UNDECODABLE_PREFIX) => Some(
            Status::invalid_argument(format!("request: could not be decoded ({m})")),
        ),
        _ => None,
    }
}

/// Rewrites decoder errors in trailers-only answers (how tonic answers a unary
/// request it could not read).
#[derive(Debug, Clone, Copy, Default)]
pub struct DecodeStatusLayer;

impl<S> Layer<S> for DecodeStatusLayer {
    type Service = DecodeStatus<S>;
    fn layer(&self, inner: S) -> Self::Service {
        DecodeStatus { inner }
    }
}

#[derive(Debug, Clone)]
pub struct DecodeStatus<S> {
    inner: S,
}

impl<S, Req, B> Service<Req> for DecodeStatus<S>
where
    S: Service<Req, Response = http::Response<B>>,
    S::Future: Send + 'static,
{
    type Response = http::Response<B>;
    type Error = S::Error;
    type Future = std::pin::Pin<
        Box<dyn std::future::Future<Output = Result<Self::Response, Self::Error>> + Send>,
    >;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, req: Req) -> Self::Future {
        let fut = self.inner.call(req);
        Box::pin(async move {
            let mut response = fut.await?;
            let rewritten = Status::from_header_map(response.headers())
                .as_ref()
                .and_then(documented_decode_status);
            if let Some(status) = rewritten {
                let headers = response.headers_mut();
                headers.remove("grpc-message");
                headers.remove("grpc-status-details-bin");
                let _ = status.add_header(headers);
            }
            Ok(response)
        })
    }
}

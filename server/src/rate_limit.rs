//! A per-peer request-rate limit: a token bucket per key, refilled at
//! `limits.requests_per_s_per_peer` up to `limits.request_burst_per_peer`. A request
//! (one RPC call; messages on an open stream are not counted) past it is answered
//! RESOURCE_EXHAUSTED without reaching the service.
//!
//! The key is the peer's IP address today; `RateKey` is where a per-token key goes
//! once requests carry tokens (a token's bucket would then be looked up first).

use crate::refusals::Refusals;
use parking_lot::Mutex;
use std::collections::HashMap;
use std::net::{IpAddr, SocketAddr};
use std::sync::Arc;
use std::task::{Context, Poll};
use std::time::Instant;
use tonic::Status;
use tonic::codegen::http;
use tonic::transport::server::{TcpConnectInfo, TlsConnectInfo};
use tower::{Layer, Service};

/// Who a request is counted against.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub(crate) enum RateKey {
    Peer(IpAddr),
}

/// Buckets kept before full (idle) ones are dropped, so memory stays bounded.
const MAX_BUCKETS: usize = 4096;

#[derive(Debug, Clone, Copy)]
struct Bucket {
    tokens: f64,
    at: Instant,
}

/// Token buckets, one per key.
pub(crate) struct RateLimiter {
    rate_per_s: f64,
    burst: f64,
    buckets: Mutex<HashMap<RateKey, Bucket>>,
}

impl RateLimiter {
    pub fn new(rate_per_s: f64, burst: u32) -> Self {
        Self {
            rate_per_s,
            burst: f64::from(burst),
            buckets: Mutex::new(HashMap::new()),
        }
    }

    /// Takes one token for `key` at `now`; false when its bucket is empty.
    pub fn admit(&self, key: RateKey, now: Instant) -> bool {
        let mut buckets = self.buckets.lock();
        if buckets.len() >= MAX_BUCKETS && !buckets.contains_key(&key) {
            let (rate, burst) = (self.rate_per_s, self.burst);
            buckets.retain(|_, b| b.tokens + rate * now.duration_since(b.at).as_secs_f64() < burst);
        }
        let b = buckets.entry(key).or_insert(Bucket {
            tokens: self.burst,
            at: now,
        });
        let refill = self.rate_per_s * now.duration_since(b.at).as_secs_f64();
        b.tokens = (b.tokens + refill).min(self.burst);
        b.at = now;
        if b.tokens >= 1.0 {
            b.tokens -= 1.0;
            true
        } else {
            false
        }
    }
}

/// The peer of a request, from the connection info tonic attaches (wrapped in
/// `TlsConnectInfo` on a TLS connection: without that case TLS peers would share no
/// bucket and never be limited).
fn peer_of<B>(req: &http::Request<B>) -> Option<SocketAddr> {
    let ext = req.extensions();
    ext.get::<TcpConnectInfo>()
        .and_then(|i| i.remote_addr())
        .or_else(|| {
            ext.get::<TlsConnectInfo<TcpConnectInfo>>()
                .and_then(|i| i.get_ref().remote_addr())
        })
}

#[derive(Clone)]
pub(crate) struct RateLimitLayer {
    limiter: Arc<RateLimiter>,
    refusals: Arc<Refusals>,
}

impl RateLimitLayer {
    pub fn new(limiter: RateLimiter, refusals: Arc<Refusals>) -> Self {
        Self {
            limiter: Arc::new(limiter),
            refusals,
        }
    }
}

impl<S> Layer<S> for RateLimitLayer {
    type Service = RateLimit<S>;
    fn layer(&self, inner: S) -> Self::Service {
        RateLimit {
            inner,
            layer: self.clone(),
        }
    }
}

#[derive(Clone)]
pub(crate) struct RateLimit<S> {
    inner: S,
    layer: RateLimitLayer,
}

impl<S, B, ResBody> Service<http::Request<B>> for RateLimit<S>
where
    S: Service<http::Request<B>, Response = http::Response<ResBody>>,
    S::Future: Send + 'static,
    S::Error: Send + 'static,
    ResBody: Default + Send + 'static,
{
    type Response = http::Response<ResBody>;
    type Error = S::Error;
    type Future = std::pin::Pin<
        Box<dyn std::future::Future<Output = Result<Self::Response, Self::Error>> + Send>,
    >;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, req: http::Request<B>) -> Self::Future {
        if let Some(peer) = peer_of(&req)
            && !self
                .layer
                .limiter
                .admit(RateKey::Peer(peer.ip()), Instant::now())
        {
            let status = Status::resource_exhausted(format!(
                "rate limit: more than {} requests per second from {}",
                self.layer.limiter.rate_per_s,
                peer.ip()
            ));
            self.layer
                .refusals
                .request_refused(req.uri().path(), "", "", Some(peer), &status);
            return Box::pin(async move { Ok(status.into_http()) });
        }
        let fut = self.inner.call(req);
        Box::pin(fut)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn a_bucket_allows_its_burst_then_the_rate() {
        let limiter = RateLimiter::new(10.0, 5);
        let key = RateKey::Peer(IpAddr::from([127, 0, 0, 1]));
        let other = RateKey::Peer(IpAddr::from([127, 0, 0, 2]));
        let t0 = Instant::now();
        let admitted = (0..20).filter(|_| limiter.admit(key, t0)).count();
        assert_eq!(admitted, 5);
        assert!(limiter.admit(other, t0), "buckets are per key");
        // 0.35 s later: 3 more tokens at 10/s.
        let t1 = t0 + Duration::from_millis(350);
        let admitted = (0..20).filter(|_| limiter.admit(key, t1)).count();
        assert_eq!(admitted, 3);
    }
}

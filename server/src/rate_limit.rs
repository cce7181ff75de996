//! A per-token / per-peer request-rate limit: a token bucket per key, refilled at
//! `limits.requests_per_s_per_peer` up to `limits.request_burst_per_peer`. A request
//! (one RPC call; messages on an open stream are not counted) past it is answered
//! RESOURCE_EXHAUSTED without reaching the service, and counted in
//! `locus_rejected_requests_total` as `rate_limited` (apart from the service's own
//! `resource_exhausted`, so an operator tells a noisy client from a full server).
//!
//! A request whose `authorization: Bearer …` names a configured token counts against
//! that token (by its name from the config: the plain token is neither kept nor
//! logged), wherever it comes from: two robots behind one NAT address keep their own
//! budgets, and one token cannot multiply its budget by opening connections from
//! several addresses. Every other request (no tokens configured, no token, or one the
//! server does not know) counts against the peer's IP address, so made-up tokens
//! cannot open fresh buckets.
//!
//! Health checks (`grpc.health.v1.Health`) are not counted: an orchestrator's probe or
//! a proxy's check shares the address of the clients it fronts, and a refused probe
//! would take a busy but healthy server out of service. They are cheap (no field,
//! no filter), so one client calling them without pause costs a share of the I/O
//! threads, not the filters; the connection cap bounds how many connections do.

use crate::auth::Tokens;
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
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub(crate) enum RateKey {
    Peer(IpAddr),
    /// A configured token, by its name (names are unique in the config).
    Token(Arc<str>),
}

impl RateKey {
    /// The key of a request from `peer` with `authorization` (the header's value):
    /// the token's when it is a configured one, else the peer's address; None for a
    /// request without either (no connection info: not limited).
    fn of(tokens: &Tokens, authorization: Option<&str>, peer: Option<SocketAddr>) -> Option<Self> {
        if !tokens.is_open()
            && authorization.is_some()
            && let Ok(principal) = tokens.authenticate_header(authorization)
        {
            return Some(Self::Token(principal.name.into()));
        }
        peer.map(|p| Self::Peer(p.ip()))
    }

    /// Whose budget ran out, for the refusal's message.
    fn describe(&self) -> String {
        match self {
            Self::Peer(ip) => format!("from {ip}"),
            Self::Token(name) => format!("for token '{name}'"),
        }
    }
}

/// The path prefix of the health service's calls, which the limit leaves alone.
const HEALTH_PATH: &str = "/grpc.health.v1.Health/";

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
    /// The configured tokens, to key a request by its token.
    tokens: Arc<Tokens>,
}

impl RateLimitLayer {
    pub fn new(limiter: RateLimiter, refusals: Arc<Refusals>, tokens: Arc<Tokens>) -> Self {
        Self {
            limiter: Arc::new(limiter),
            refusals,
            tokens,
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
        if req.uri().path().starts_with(HEALTH_PATH) {
            return Box::pin(self.inner.call(req));
        }
        let peer = peer_of(&req);
        let authorization = req
            .headers()
            .get(http::header::AUTHORIZATION)
            .and_then(|v| v.to_str().ok());
        if let Some(key) = RateKey::of(&self.layer.tokens, authorization, peer)
            && !self.layer.limiter.admit(key.clone(), Instant::now())
        {
            // The next token is one period away: the caller may retry after it (at
            // most an hour, so that a tiny rate still gives a representable wait).
            let refill = std::time::Duration::from_secs_f64(
                (1.0 / self.layer.limiter.rate_per_s).clamp(0.001, 3600.0),
            );
            let status = crate::service::status::with_retry_pushback(
                Status::resource_exhausted(format!(
                    "rate limit: more than {} requests per second {}",
                    self.layer.limiter.rate_per_s,
                    key.describe()
                )),
                refill,
            );
            crate::metrics::rejected("rate_limited");
            self.layer
                .refusals
                .request_refused(req.uri().path(), "", "", peer, &status);
            return Box::pin(async move { Ok(status.into_http()) });
        }
        let fut = self.inner.call(req);
        Box::pin(fut)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::auth::{AuthConfig, Role, TokenEntry, hash_token};
    use std::time::Duration;

    #[test]
    fn a_bucket_allows_its_burst_then_the_rate() {
        let limiter = RateLimiter::new(10.0, 5);
        let key = RateKey::Peer(IpAddr::from([127, 0, 0, 1]));
        let other = RateKey::Peer(IpAddr::from([127, 0, 0, 2]));
        let t0 = Instant::now();
        let admitted = (0..20).filter(|_| limiter.admit(key.clone(), t0)).count();
        assert_eq!(admitted, 5);
        assert!(limiter.admit(other, t0), "buckets are per key");
        // 0.35 s later: 3 more tokens at 10/s.
        let t1 = t0 + Duration::from_millis(350);
        let admitted = (0..20).filter(|_| limiter.admit(key.clone(), t1)).count();
        assert_eq!(admitted, 3);
    }

    fn tokens() -> Tokens {
        let entry = |name: &str, token: &str| TokenEntry {
            name: name.into(),
            role: Role::Observer,
            sha256: hash_token(token),
            field: None,
            robots: Vec::new(),
        };
        Tokens::new(&AuthConfig {
            allow_unauthenticated: false,
            tokens: vec![entry("screen", "s3cret"), entry("coach", "c0ach")],
        })
    }

    #[test]
    fn a_known_token_is_its_own_key_anything_else_counts_against_the_peer() {
        let t = tokens();
        let a = Some(SocketAddr::from(([10, 0, 0, 1], 5000)));
        let b = Some(SocketAddr::from(([10, 0, 0, 2], 6000)));
        let screen = RateKey::Token("screen".into());
        assert_eq!(
            RateKey::of(&t, Some("Bearer s3cret"), a),
            Some(screen.clone())
        );
        assert_eq!(
            RateKey::of(&t, Some("Bearer s3cret"), b),
            Some(screen.clone())
        );
        assert_eq!(
            RateKey::of(&t, Some("Bearer c0ach"), a),
            Some(RateKey::Token("coach".into()))
        );
        let peer_a = Some(RateKey::Peer(IpAddr::from([10, 0, 0, 1])));
        for header in [None, Some("Bearer guess"), Some("Basic s3cret"), Some("")] {
            assert_eq!(RateKey::of(&t, header, a), peer_a, "{header:?}");
        }
        // Without tokens configured every caller is the same `open` principal:
        // counted by address, never in one shared bucket.
        let open = Tokens::new(&AuthConfig::default());
        assert_eq!(RateKey::of(&open, Some("Bearer s3cret"), a), peer_a);
        assert_eq!(RateKey::of(&open, None, None), None);
        // The message names the token, never the secret.
        assert_eq!(screen.describe(), "for token 'screen'");
    }
}

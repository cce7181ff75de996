//! The HTTP side of the server (axum, same process as gRPC): the live monitor at `/`
//! with its JSON API and world feed, `/metrics` for Prometheus, `/healthz` and
//! `/readyz` for probes.
//!
//! Everything it shows comes from the same places the gRPC service answers from:
//! fields as `service::field_message`, worlds as `service::world_message` (the
//! `locus.v1.World` WatchWorld streams), serialized as JSON with the proto field names.

mod auth;
pub(crate) mod feed;
pub(crate) mod health;
pub(crate) mod metrics;
pub(crate) mod monitor;

use crate::config::HttpSettings;
use crate::error::LocusError;
use crate::session::registry::Registry;
pub(crate) use auth::token_auth;
use axum::Router;
use axum::extract::{Request, State};
use axum::http::StatusCode;
use axum::http::request::Parts;
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use health::Readiness;
use std::sync::Arc;
use tokio::net::TcpListener;
use tokio_util::sync::CancellationToken;

/// Decides whether a request to the monitor, its API or `/metrics` may proceed: `Ok`
/// lets it through, `Err(code)` answers with that code (401, 403). It sees the whole
/// request head, so a token can come in a header or, for the browser's EventSource
/// (which cannot set headers), in the query. `/healthz` and `/readyz` are never checked.
pub type HttpAuth = Arc<dyn Fn(&Parts) -> Result<(), StatusCode> + Send + Sync>;

/// What every handler shares.
#[derive(Clone)]
pub(crate) struct HttpState {
    pub registry: Arc<Registry>,
    pub settings: HttpSettings,
    pub readiness: Arc<Readiness>,
    /// Ends live feeds on shutdown.
    pub stop: CancellationToken,
    pub auth: Option<HttpAuth>,
}

/// All routes: the checked ones behind the auth hook, the probes outside it.
pub(crate) fn router(state: HttpState) -> Router {
    let checked = Router::new()
        .route("/", get(monitor::index))
        .route("/monitor.js", get(monitor::script))
        .route("/monitor.css", get(monitor::style))
        .route("/api/fields", get(monitor::fields))
        .route("/api/fields/{field_id}/world", get(feed::world))
        .route("/api/fields/{field_id}/feed", get(feed::feed))
        .route("/metrics", get(metrics::metrics))
        .route_layer(middleware::from_fn_with_state(state.clone(), check_auth));
    Router::new()
        .merge(checked)
        .route("/healthz", get(health::healthz))
        .route("/readyz", get(health::readyz))
        .with_state(state)
}

async fn check_auth(State(state): State<HttpState>, request: Request, next: Next) -> Response {
    if let Some(auth) = &state.auth {
        let (parts, body) = request.into_parts();
        if let Err(code) = auth(&parts) {
            crate::metrics::rejected(match code {
                StatusCode::UNAUTHORIZED => "unauthenticated",
                StatusCode::FORBIDDEN => "permission_denied",
                _ => "http_auth",
            });
            return (code, "not allowed\n").into_response();
        }
        return next.run(Request::from_parts(parts, body)).await;
    }
    next.run(request).await
}

/// Serves the HTTP side on `listener` until `state.stop` is cancelled; open feeds end
/// then, so the graceful shutdown completes.
pub(crate) async fn serve(listener: TcpListener, state: HttpState) -> std::io::Result<()> {
    let stop = state.stop.clone();
    axum::serve(listener, router(state))
        .with_graceful_shutdown(stop.cancelled_owned())
        .await
}

/// A domain error as an HTTP answer: the status the gRPC code maps to, the message.
pub(crate) struct HttpError(LocusError);

impl From<LocusError> for HttpError {
    fn from(e: LocusError) -> Self {
        Self(e)
    }
}

impl IntoResponse for HttpError {
    fn into_response(self) -> Response {
        crate::metrics::rejected(self.0.reason());
        let code = match &self.0 {
            LocusError::InvalidArgument { .. } | LocusError::Frame(_) => StatusCode::BAD_REQUEST,
            LocusError::NotFound(_) => StatusCode::NOT_FOUND,
            LocusError::AlreadyExists(_) => StatusCode::CONFLICT,
            LocusError::ResourceExhausted(_) | LocusError::Overloaded(_) => {
                StatusCode::TOO_MANY_REQUESTS
            }
            LocusError::FailedPrecondition(_) => StatusCode::CONFLICT,
        };
        (code, format!("{}\n", self.0)).into_response()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::ServerConfig;
    use axum::body::Body;
    use tower::ServiceExt;

    fn state(auth: Option<HttpAuth>) -> HttpState {
        let config = Arc::new(ServerConfig::default());
        HttpState {
            registry: Arc::new(Registry::with_config_fields(config).unwrap()),
            settings: HttpSettings::default(),
            readiness: Arc::new(Readiness::default()),
            stop: CancellationToken::new(),
            auth,
        }
    }

    async fn status(router: &Router, path: &str, token: Option<&str>) -> StatusCode {
        let mut request = Request::get(path);
        if let Some(t) = token {
            request = request.header("authorization", format!("Bearer {t}"));
        }
        let request = request.body(Body::empty()).unwrap();
        router.clone().oneshot(request).await.unwrap().status()
    }

    #[tokio::test]
    async fn the_auth_hook_guards_everything_but_the_probes() {
        let observer_only: HttpAuth = Arc::new(|parts: &Parts| {
            match parts.headers.get("authorization").map(|v| v.to_str()) {
                Some(Ok("Bearer observer")) => Ok(()),
                Some(_) => Err(StatusCode::FORBIDDEN),
                None => Err(StatusCode::UNAUTHORIZED),
            }
        });
        let router = router(state(Some(observer_only)));
        for path in [
            "/",
            "/monitor.js",
            "/api/fields",
            "/api/fields/default/world",
            "/metrics",
        ] {
            assert_eq!(
                status(&router, path, None).await,
                StatusCode::UNAUTHORIZED,
                "{path}"
            );
            assert_eq!(
                status(&router, path, Some("x")).await,
                StatusCode::FORBIDDEN,
                "{path}"
            );
            assert_eq!(
                status(&router, path, Some("observer")).await,
                StatusCode::OK,
                "{path}"
            );
        }
        assert_eq!(status(&router, "/healthz", None).await, StatusCode::OK);
        // Not ready until the server says so; the probe needs no token either way.
        assert_eq!(
            status(&router, "/readyz", None).await,
            StatusCode::SERVICE_UNAVAILABLE
        );
        let nope = "/api/fields/nope/world";
        assert_eq!(
            status(&router, nope, Some("observer")).await,
            StatusCode::NOT_FOUND
        );
        let bad = "/api/fields/bad%20id/feed";
        assert_eq!(
            status(&router, bad, Some("observer")).await,
            StatusCode::BAD_REQUEST
        );
    }

    #[tokio::test]
    async fn without_a_hook_every_route_answers() {
        let router = router(state(None));
        assert_eq!(status(&router, "/", None).await, StatusCode::OK);
        assert_eq!(status(&router, "/api/fields", None).await, StatusCode::OK);
    }
}

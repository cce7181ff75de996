//! Runs the gRPC server: the Localization service, reflection (v1 and v1alpha),
//! health, and a graceful shutdown bounded by `limits.shutdown_grace_s`; TLS when
//! `[tls]` names a certificate, tokens on the Localization service when `[auth]` has
//! some (health and reflection stay open).
//! With a `[store]` data directory it restores the store before serving, snapshots it
//! every interval and once more after the shutdown. Given a listener for it, the HTTP
//! side (`http`: monitor, metrics, probes), behind the same tokens.

use crate::auth::Tokens;
use crate::config::ServerConfig;
use crate::connections;
use crate::http::HttpState;
use crate::http::health::Readiness;
use crate::rate_limit::{RateLimitLayer, RateLimiter};
use crate::record::{self, Recorder};
use crate::refusals::Refusals;
use crate::service::LocalizationService;
use crate::service::auth::Authenticate;
use crate::service::codec_status::DecodeStatusLayer;
use crate::session::registry::Registry;
use crate::store::Store;
use locus_proto::v1::localization_server::LocalizationServer;
use std::future::Future;
use std::sync::Arc;
use std::time::Duration;
use tokio::net::TcpListener;
use tokio_util::sync::CancellationToken;
use tonic::transport::Server;
use tracing::{info, warn};

/// Serves gRPC on `listener` until `shutdown` completes, then ends open streams and
/// returns within the configured grace period. No HTTP side (see `run_with_http`).
pub async fn run(
    listener: TcpListener,
    config: ServerConfig,
    shutdown: impl Future<Output = ()>,
) -> anyhow::Result<()> {
    serve(listener, None, config, shutdown).await
}

/// As `run`, with the HTTP side (monitor, `/metrics`, `/healthz`, `/readyz`) on
/// `http`; bind it to 127.0.0.1:0 to learn an ephemeral address from the listener.
pub async fn run_with_http(
    listener: TcpListener,
    http: TcpListener,
    config: ServerConfig,
    shutdown: impl Future<Output = ()>,
) -> anyhow::Result<()> {
    serve(listener, Some(http), config, shutdown).await
}

async fn serve(
    listener: TcpListener,
    http: Option<TcpListener>,
    config: ServerConfig,
    shutdown: impl Future<Output = ()>,
) -> anyhow::Result<()> {
    config.validate().map_err(anyhow::Error::msg)?;
    let tokens = Arc::new(Tokens::new(&config.auth));
    check_exposure(&listener, &config, &tokens)?;
    let tls = config.tls.server_config()?;
    let grace = config.limits.shutdown_grace();
    let snapshot_interval = config.store.snapshot_interval();
    let http_settings = config.http;
    let drain = Duration::from_secs_f64(http_settings.shutdown_drain_s);
    let config = Arc::new(config);
    let store = Store::open(&config.store)?.map(Arc::new);
    let registry = Arc::new(match &store {
        Some(store) => store.restore(config.clone())?,
        None => Registry::with_config_fields(config.clone())?,
    });
    let stop = CancellationToken::new();
    let snapshots = store
        .clone()
        .map(|s| s.spawn_snapshots(registry.clone(), snapshot_interval, stop.clone()));
    let recording = (!config.record.dir.is_empty())
        .then(|| record::start(config.record.dir.clone().into(), &config, registry.clone()))
        .transpose()?;
    let recorder = recording
        .as_ref()
        .map_or_else(Recorder::off, |r| r.recorder.clone());
    let refusals = Arc::new(Refusals::default());
    let limits = registry.config().limits;
    let service = LocalizationService::new(registry.clone(), stop.clone(), refusals.clone())
        .recording(recorder);
    let readiness = Arc::new(Readiness::default());
    let http_task = http.map(|listener| {
        // Installs the metrics recorder before the first request is counted.
        crate::metrics::handle();
        let state = HttpState {
            registry: registry.clone(),
            settings: http_settings,
            readiness: readiness.clone(),
            stop: stop.clone(),
            // The gRPC side's tokens: an observer (or better) token admits the
            // monitor, its API and /metrics.
            auth: crate::http::token_auth(tokens.clone()),
        };
        tokio::spawn(crate::http::serve(listener, state))
    });

    let (health, health_service) = tonic_health::server::health_reporter();
    health
        .set_serving::<LocalizationServer<LocalizationService>>()
        .await;
    let reflection_v1 = tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(locus_proto::FILE_DESCRIPTOR_SET)
        .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
        .build_v1()?;
    let reflection_v1alpha = tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(locus_proto::FILE_DESCRIPTOR_SET)
        .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
        .build_v1alpha()?;

    let incoming = connections::incoming(listener, &limits, refusals.clone(), stop.clone());
    let rate_limit = RateLimitLayer::new(
        RateLimiter::new(
            limits.requests_per_s_per_peer,
            limits.request_burst_per_peer,
        ),
        refusals.clone(),
        tokens.clone(),
    );
    let mut builder = Server::builder();
    if let Some(tls) = tls {
        builder = builder.tls_config(tls)?;
    }
    let serve = builder
        .http2_keepalive_interval(Some(limits.http2_keepalive_interval()))
        .http2_keepalive_timeout(Some(limits.http2_keepalive_timeout()))
        .max_concurrent_streams(limits.max_streams_per_connection)
        .layer(rate_limit)
        .layer(DecodeStatusLayer)
        .trace_fn(|req| tracing::debug_span!("grpc", path = %req.uri().path()))
        .add_service(LocalizationServer::with_interceptor(
            service,
            Authenticate::new(tokens, refusals),
        ))
        .add_service(health_service)
        .add_service(reflection_v1)
        .add_service(reflection_v1alpha)
        .serve_with_incoming_shutdown(incoming, stop.clone().cancelled_owned());
    tokio::pin!(serve);
    readiness.set(true);

    tokio::select! {
        result = &mut serve => {
            if let Some(r) = recording {
                r.finish().await;
            }
            return result.map_err(Into::into);
        }
        () = shutdown => {}
    }
    info!(fields = registry.list().len(), "shutting down");
    readiness.set(false);
    health
        .set_not_serving::<LocalizationServer<LocalizationService>>()
        .await;
    if !drain.is_zero() {
        info!(?drain, "not ready; draining before streams end");
        // Still serving (the server future keeps accepting) while load balancers notice.
        tokio::select! {
            result = &mut serve => return result.map_err(Into::into),
            () = tokio::time::sleep(drain) => {}
        }
    }
    stop.cancel();
    let http_done = async {
        if let Some(task) = http_task {
            match task.await {
                Ok(Err(e)) => warn!(error = %e, "HTTP side ended with an error"),
                Err(e) => warn!(error = %e, "HTTP side panicked"),
                Ok(Ok(())) => {}
            }
        }
    };
    match tokio::time::timeout(grace, async { tokio::join!(serve, http_done).0 }).await {
        Ok(result) => result?,
        Err(_) => warn!(
            ?grace,
            "connections still open after the grace period; closing"
        ),
    }
    if let Some(store) = store {
        if let Some(task) = snapshots {
            let _ = task.await;
        }
        let registry = registry.clone();
        tokio::task::spawn_blocking(move || store.snapshot(&registry)).await??;
        info!("final snapshot written");
    }
    if let Some(r) = recording {
        r.finish().await;
    }
    info!("stopped");
    Ok(())
}

/// Completes on SIGINT (Ctrl-C) or, on Unix, SIGTERM.
pub async fn shutdown_signal() {
    let ctrl_c = async {
        if tokio::signal::ctrl_c().await.is_err() {
            std::future::pending::<()>().await;
        }
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        () = ctrl_c => {}
        () = term => {}
    }
}

/// Refuses to serve anyone on the network without tokens unless the config (or
/// `--allow-unauthenticated`) says so; warns when it does, and when tokens would
/// cross the network in plaintext.
fn check_exposure(
    listener: &TcpListener,
    config: &ServerConfig,
    tokens: &Tokens,
) -> anyhow::Result<()> {
    let addr = listener.local_addr()?;
    if addr.ip().is_loopback() {
        return Ok(());
    }
    if tokens.is_open() {
        if !config.auth.allow_unauthenticated {
            anyhow::bail!(
                "refusing to serve {addr} without tokens: anyone who can reach it could \
                 delete fields and drive robots. Configure [[auth.tokens]] (see README, \
                 \"Security on a LAN\"), listen on 127.0.0.1, or pass --allow-unauthenticated"
            );
        }
        warn!(%addr, "serving a non-loopback address WITHOUT authentication (--allow-unauthenticated)");
    } else if !config.tls.enabled() {
        warn!(%addr, "tokens travel in plaintext: give --tls-cert and --tls-key");
    }
    Ok(())
}

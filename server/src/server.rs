//! Runs the gRPC server: the Localization service, reflection (v1 and v1alpha),
//! health, and a graceful shutdown bounded by `limits.shutdown_grace_s`; and, when
//! given a listener for it, the HTTP side (`http`: monitor, metrics, probes).

use crate::config::ServerConfig;
use crate::http::health::Readiness;
use crate::http::{HttpAuth, HttpState};
use crate::service::LocalizationService;
use crate::session::registry::Registry;
use locus_proto::v1::localization_server::LocalizationServer;
use std::future::Future;
use std::sync::Arc;
use std::time::Duration;
use tokio::net::TcpListener;
use tokio_stream::StreamExt;
use tokio_stream::wrappers::TcpListenerStream;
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
    let grace = config.limits.shutdown_grace();
    let http_settings = config.http;
    let drain = Duration::from_secs_f64(http_settings.shutdown_drain_s);
    let registry = Arc::new(Registry::with_config_fields(Arc::new(config))?);
    let stop = CancellationToken::new();
    let service = LocalizationService::new(registry.clone(), stop.clone());
    let readiness = Arc::new(Readiness::default());
    let http_task = http.map(|listener| {
        // Installs the metrics recorder before the first request is counted.
        crate::metrics::handle();
        // Merge point for the token store: an observer token admits the monitor,
        // its API and /metrics. None: every HTTP request is allowed.
        let auth: Option<HttpAuth> = None;
        let state = HttpState {
            registry: registry.clone(),
            settings: http_settings,
            readiness: readiness.clone(),
            stop: stop.clone(),
            auth,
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

    let incoming = TcpListenerStream::new(listener).map(|conn| {
        conn.inspect(|stream| {
            let _ = stream.set_nodelay(true);
        })
    });
    let serve = Server::builder()
        .trace_fn(|req| tracing::debug_span!("grpc", path = %req.uri().path()))
        .add_service(LocalizationServer::new(service))
        .add_service(health_service)
        .add_service(reflection_v1)
        .add_service(reflection_v1alpha)
        .serve_with_incoming_shutdown(incoming, stop.clone().cancelled_owned());
    tokio::pin!(serve);
    readiness.set(true);

    tokio::select! {
        result = &mut serve => return result.map_err(Into::into),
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

//! Runs the gRPC server: the Localization service, reflection (v1 and v1alpha),
//! health, and a graceful shutdown bounded by `limits.shutdown_grace_s`.

use crate::config::ServerConfig;
use crate::record::{self, Recorder};
use crate::service::LocalizationService;
use crate::session::registry::Registry;
use locus_proto::v1::localization_server::LocalizationServer;
use std::future::Future;
use std::sync::Arc;
use tokio::net::TcpListener;
use tokio_stream::StreamExt;
use tokio_stream::wrappers::TcpListenerStream;
use tokio_util::sync::CancellationToken;
use tonic::transport::Server;
use tracing::{info, warn};

/// Serves on `listener` until `shutdown` completes, then ends open streams and
/// returns within the configured grace period.
pub async fn run(
    listener: TcpListener,
    config: ServerConfig,
    shutdown: impl Future<Output = ()>,
) -> anyhow::Result<()> {
    config.validate().map_err(anyhow::Error::msg)?;
    let grace = config.limits.shutdown_grace();
    let config = Arc::new(config);
    let registry = Arc::new(Registry::with_config_fields(config.clone())?);
    let stop = CancellationToken::new();
    let recording = (!config.record.dir.is_empty())
        .then(|| record::start(config.record.dir.clone().into(), &config, registry.clone()))
        .transpose()?;
    let recorder = recording
        .as_ref()
        .map_or_else(Recorder::off, |r| r.recorder.clone());
    let service = LocalizationService::new(registry.clone(), stop.clone()).recording(recorder);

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
    health
        .set_not_serving::<LocalizationServer<LocalizationService>>()
        .await;
    stop.cancel();
    match tokio::time::timeout(grace, serve).await {
        Ok(result) => result?,
        Err(_) => warn!(
            ?grace,
            "connections still open after the grace period; closing"
        ),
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

//! How the client reaches a server: plaintext (`http://`, or `HOST:PORT` without a
//! scheme) or TLS (`https://`, verified against `ca` or else the webpki roots),
//! optionally with a client certificate (mutual TLS) and a bearer token. Nothing
//! falls back: an `https://` URL never speaks plaintext, and TLS options with an
//! `http://` URL are an error rather than ignored.

use crate::{ClientError, LocusClient, normalize_url};
use std::path::{Path, PathBuf};
use std::time::Duration;
use tonic::metadata::{Ascii, MetadataValue};
use tonic::service::Interceptor;
use tonic::transport::{Certificate, ClientTlsConfig, Endpoint, Identity};

/// Environment variable the token is read from when none is given.
pub const TOKEN_ENV: &str = "LOCUS_TOKEN";

/// Everything needed to connect.
#[derive(Debug, Clone)]
pub struct ConnectOptions {
    /// `http://HOST:PORT`, `https://HOST:PORT`, or `HOST:PORT` (= `http://`).
    pub url: String,
    /// Give up connecting after this long.
    pub timeout: Duration,
    /// PEM CA certificate(s) to verify an `https://` server with; without, the
    /// webpki (Mozilla) roots.
    pub ca: Option<PathBuf>,
    /// PEM client certificate and key, for servers that require mutual TLS.
    pub client_cert: Option<PathBuf>,
    pub client_key: Option<PathBuf>,
    /// Sent as `authorization: Bearer TOKEN` on every call.
    pub token: Option<String>,
}

impl ConnectOptions {
    /// Plain options for `url`; the token comes from `LOCUS_TOKEN` when it is set.
    pub fn new(url: &str, timeout: Duration) -> Self {
        Self {
            url: url.to_string(),
            timeout,
            ca: None,
            client_cert: None,
            client_key: None,
            token: std::env::var(TOKEN_ENV).ok().filter(|t| !t.is_empty()),
        }
    }

    /// Connects, verifying the server when the URL is `https://`.
    pub async fn connect(&self) -> Result<LocusClient, ClientError> {
        let url = &self.url;
        let full = normalize_url(url)?;
        let token = BearerToken::new(self.token.as_deref())?;
        let endpoint = Endpoint::from_shared(full.clone()).map_err(|e| ClientError::Url {
            url: url.to_string(),
            reason: e.to_string(),
        })?;
        let authority = endpoint
            .uri()
            .authority()
            .map_or_else(|| full.clone(), |a| a.to_string());
        let tls = endpoint.uri().scheme_str() == Some("https");
        let mut endpoint = endpoint.connect_timeout(self.timeout).tcp_nodelay(true);
        if tls {
            endpoint = endpoint
                .tls_config(self.tls_config()?)
                .map_err(|e| ClientError::Tls(e.to_string()))?;
        } else if self.ca.is_some() || self.client_cert.is_some() || self.client_key.is_some() {
            return Err(ClientError::Tls(format!(
                "--ca/--client-cert/--client-key need an https:// server URL, not '{url}'"
            )));
        }
        let timeout = self.timeout;
        let channel = tokio::time::timeout(timeout, endpoint.connect())
            .await
            .map_err(|_| ClientError::ConnectTimeout {
                url: full.clone(),
                authority: authority.clone(),
                timeout,
            })?
            .map_err(|error| ClientError::Connect {
                url: full.clone(),
                authority,
                error,
            })?;
        Ok(LocusClient::with_token(channel, token))
    }

    fn tls_config(&self) -> Result<ClientTlsConfig, ClientError> {
        let mut config = ClientTlsConfig::new();
        config = match &self.ca {
            Some(ca) => config.ca_certificate(Certificate::from_pem(read(ca, "--ca")?)),
            None => config.with_webpki_roots(),
        };
        match (&self.client_cert, &self.client_key) {
            (Some(cert), Some(key)) => Ok(config.identity(Identity::from_pem(
                read(cert, "--client-cert")?,
                read(key, "--client-key")?,
            ))),
            (None, None) => Ok(config),
            _ => Err(ClientError::Tls(
                "give both --client-cert and --client-key".into(),
            )),
        }
    }
}

fn read(path: &Path, flag: &str) -> Result<Vec<u8>, ClientError> {
    std::fs::read(path).map_err(|e| ClientError::Tls(format!("{flag} {}: {e}", path.display())))
}

/// Adds `authorization: Bearer TOKEN` to every call (nothing without a token).
#[derive(Debug, Clone, Default)]
pub struct BearerToken(Option<MetadataValue<Ascii>>);

impl BearerToken {
    pub fn new(token: Option<&str>) -> Result<Self, ClientError> {
        token
            .map(|t| {
                format!("Bearer {}", t.trim()).parse().map_err(|_| {
                    ClientError::Tls("the token must be printable ASCII without spaces".into())
                })
            })
            .transpose()
            .map(Self)
    }
}

impl Interceptor for BearerToken {
    fn call(
        &mut self,
        mut request: tonic::Request<()>,
    ) -> Result<tonic::Request<()>, tonic::Status> {
        if let Some(value) = &self.0 {
            request
                .metadata_mut()
                .insert("authorization", value.clone());
        }
        Ok(request)
    }
}

//! TLS for the gRPC server (rustls): the `[tls]` config section and `--tls-*` flags.

use anyhow::Context;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use tonic::transport::{Certificate, Identity, ServerTlsConfig};

/// The `[tls]` config section. Without `cert` the server speaks plaintext.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TlsConfig {
    /// PEM certificate chain of the server (`--tls-cert`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cert: Option<PathBuf>,
    /// PEM private key of that certificate (`--tls-key`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub key: Option<PathBuf>,
    /// PEM CA certificate(s): clients must present a certificate signed by one
    /// (mutual TLS, `--tls-client-ca`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub client_ca: Option<PathBuf>,
}

impl TlsConfig {
    pub fn validate(&self) -> Result<(), String> {
        match (&self.cert, &self.key, &self.client_ca) {
            (Some(_), None, _) | (None, Some(_), _) => {
                Err("tls: give both cert and key (--tls-cert, --tls-key)".into())
            }
            (None, None, Some(_)) => {
                Err("tls.client_ca needs tls.cert and tls.key (mutual TLS is TLS)".into())
            }
            _ => Ok(()),
        }
    }

    pub fn enabled(&self) -> bool {
        self.cert.is_some()
    }

    /// The rustls server config, reading the files; `None` for plaintext.
    pub fn server_config(&self) -> anyhow::Result<Option<ServerTlsConfig>> {
        self.validate().map_err(anyhow::Error::msg)?;
        let (Some(cert), Some(key)) = (&self.cert, &self.key) else {
            return Ok(None);
        };
        let identity = Identity::from_pem(read(cert, "tls.cert")?, read(key, "tls.key")?);
        let mut config = ServerTlsConfig::new().identity(identity);
        if let Some(ca) = &self.client_ca {
            config = config.client_ca_root(Certificate::from_pem(read(ca, "tls.client_ca")?));
        }
        Ok(Some(config))
    }
}

fn read(path: &Path, what: &str) -> anyhow::Result<Vec<u8>> {
    std::fs::read(path).with_context(|| format!("{what}: reading {}", path.display()))
}

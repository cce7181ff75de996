//! `locus fields --cluster`: the fields of every server of a sharded deployment,
//! each with the server that holds it. A field is meant to live on exactly one
//! server (the proxy routes it by its `x-locus-field` key); one found on two is an
//! error, as is a server that does not answer.

use super::read::{FIELD_COLUMNS, field_row, fields_json};
use super::table::{Align, print};
use locus_client::{ClientError, ConnectOptions, normalize_url, proto};
use std::collections::BTreeMap;

/// Every server `entries` name: each entry a URL; an http:// host that resolves to
/// several addresses (a Kubernetes headless Service) stands for each of them.
pub async fn expand(entries: &[String]) -> Result<Vec<String>, ClientError> {
    let mut servers = Vec::new();
    for entry in entries {
        let url = normalize_url(entry)?;
        let Some(authority) = url.strip_prefix("http://") else {
            servers.push(url);
            continue;
        };
        let authority = authority.trim_end_matches('/').to_string();
        match tokio::net::lookup_host(authority.as_str()).await {
            Ok(addrs) => {
                let mut addrs: Vec<_> = addrs.collect();
                addrs.sort();
                addrs.dedup();
                if addrs.len() > 1 {
                    servers.extend(addrs.iter().map(|a| format!("http://{a}")));
                } else {
                    servers.push(url);
                }
            }
            Err(_) => servers.push(url),
        }
    }
    servers.dedup();
    Ok(servers)
}

/// What the cluster listing found.
pub struct ClusterListing {
    /// (server, field) for every field of every server that answered.
    pub fields: Vec<(String, proto::Field)>,
    /// Servers that did not answer, with why.
    pub unreachable: Vec<(String, ClientError)>,
}

impl ClusterListing {
    /// Fields found on more than one server, with those servers.
    pub fn duplicates(&self) -> BTreeMap<String, Vec<String>> {
        let mut by_field: BTreeMap<String, Vec<String>> = BTreeMap::new();
        for (server, field) in &self.fields {
            by_field
                .entry(field.field_id.clone())
                .or_default()
                .push(server.clone());
        }
        by_field.retain(|_, servers| servers.len() > 1);
        by_field
    }
}

/// Asks every server for its fields, all at once; `how` gives the timeout, TLS files
/// and token of every connection (its URL is replaced by each server's).
pub async fn list(servers: &[String], how: &ConnectOptions) -> ClusterListing {
    let asks = servers.iter().map(|server| async move {
        let result = async {
            let options = ConnectOptions {
                url: server.clone(),
                ..how.clone()
            };
            let mut client = options.connect().await?;
            client.list_fields().await
        }
        .await;
        (server.clone(), result)
    });
    let mut listing = ClusterListing {
        fields: Vec::new(),
        unreachable: Vec::new(),
    };
    for (server, result) in futures::future::join_all(asks).await {
        match result {
            Ok(fields) => listing
                .fields
                .extend(fields.into_iter().map(|f| (server.clone(), f))),
            Err(e) => listing.unreachable.push((server, e)),
        }
    }
    listing
}

/// Prints the listing (a table with a SERVER column, or JSON objects with "server")
/// and fails when a server did not answer or a field lives on two servers.
pub async fn fields(entries: &[String], how: &ConnectOptions, json: bool) -> anyhow::Result<()> {
    let servers = expand(entries).await?;
    let listing = list(&servers, how).await;
    if json {
        let mut items = Vec::new();
        for (server, field) in &listing.fields {
            let mut value = fields_json(std::slice::from_ref(field))[0].clone();
            value["server"] = server.clone().into();
            items.push(value);
        }
        println!("{}", serde_json::Value::Array(items));
    } else {
        let mut header = vec!["SERVER"];
        header.extend(FIELD_COLUMNS.iter().map(|(name, _)| *name));
        let mut align = vec![Align::Left];
        align.extend(FIELD_COLUMNS.iter().map(|(_, a)| *a));
        let rows: Vec<Vec<String>> = listing
            .fields
            .iter()
            .map(|(server, field)| {
                let mut row = vec![server.clone()];
                row.extend(field_row(field));
                row
            })
            .collect();
        print(&header, &align, &rows);
    }
    let duplicates = listing.duplicates();
    for (field, servers) in &duplicates {
        eprintln!(
            "warning: field '{field}' is on {} servers: {}",
            servers.len(),
            servers.join(", ")
        );
    }
    if let Some((server, error)) = listing.unreachable.into_iter().next() {
        return Err(anyhow::Error::new(error).context(format!("server {server}")));
    }
    if !duplicates.is_empty() {
        anyhow::bail!("{} field(s) on more than one server", duplicates.len());
    }
    Ok(())
}

//! Bearer tokens from the config file, stored as SHA-256 hashes, and the one place a
//! presented token is turned into a `Principal`.

use super::roles::{Principal, Role};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::collections::HashSet;
use subtle::ConstantTimeEq;
use thiserror::Error;

/// The `[auth]` config section.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AuthConfig {
    /// Serve a non-loopback address without tokens (anyone on the network may do
    /// anything); also `--allow-unauthenticated`.
    pub allow_unauthenticated: bool,
    /// `[[auth.tokens]]`: who may connect. None: the server is open (loopback only,
    /// unless `allow_unauthenticated`).
    pub tokens: Vec<TokenEntry>,
}

/// One `[[auth.tokens]]` entry.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TokenEntry {
    /// Shown in logs and refusals; never the token itself.
    pub name: String,
    pub role: Role,
    /// SHA-256 of the token, 64 hex digits (`locus-server hash-token`).
    pub sha256: String,
    /// Robot role: the field it may use (required for robots, refused for others).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub field: Option<String>,
    /// Robot role: robot ids it may drive; empty or absent means any on its field.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub robots: Vec<String>,
}

/// Why a request has no principal (UNAUTHENTICATED).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum AuthError {
    #[error("no token: send `authorization: Bearer TOKEN`")]
    Missing,
    #[error("authorization is not `Bearer TOKEN`")]
    Malformed,
    #[error("unknown token")]
    Unknown,
}

/// The SHA-256 of a token as 64 lowercase hex digits: what `sha256` in the config holds.
pub fn hash_token(token: &str) -> String {
    Sha256::digest(token.as_bytes())
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

fn parse_hash(hex: &str) -> Option<[u8; 32]> {
    if hex.len() != 64 || !hex.is_ascii() {
        return None;
    }
    let mut out = [0u8; 32];
    for (i, byte) in out.iter_mut().enumerate() {
        *byte = u8::from_str_radix(&hex[2 * i..2 * i + 2], 16).ok()?;
    }
    Some(out)
}

impl AuthConfig {
    /// Checks every entry: hashes, unique names and hashes, scopes that fit the role.
    pub fn validate(&self) -> Result<(), String> {
        let mut names = HashSet::new();
        let mut hashes = HashSet::new();
        for t in &self.tokens {
            let at = format!("auth.tokens[name={}]", t.name);
            if t.name.is_empty() {
                return Err("auth.tokens: every entry needs a non-empty name".into());
            }
            if !names.insert(t.name.as_str()) {
                return Err(format!("auth.tokens: duplicate name '{}'", t.name));
            }
            let Some(hash) = parse_hash(&t.sha256) else {
                return Err(format!(
                    "{at}.sha256: must be 64 hex digits (make one with `locus-server hash-token`)"
                ));
            };
            if !hashes.insert(hash) {
                return Err(format!("{at}.sha256: the same token as another entry"));
            }
            match (t.role, &t.field) {
                (Role::Robot, None) => {
                    return Err(format!("{at}: a robot token needs `field`"));
                }
                (Role::Admin | Role::Observer, Some(_)) => {
                    return Err(format!("{at}: only robot tokens take `field`"));
                }
                (Role::Admin | Role::Observer, None) if !t.robots.is_empty() => {
                    return Err(format!("{at}: only robot tokens take `robots`"));
                }
                _ => {}
            }
        }
        Ok(())
    }
}

/// The configured tokens, ready to check presented ones.
#[derive(Debug, Clone, Default)]
pub struct Tokens {
    entries: Vec<([u8; 32], Principal)>,
}

impl Tokens {
    /// From a validated config (entries with a bad hash are skipped; `validate` refuses them).
    pub fn new(config: &AuthConfig) -> Self {
        let entries = config
            .tokens
            .iter()
            .filter_map(|t| {
                let hash = parse_hash(&t.sha256)?;
                Some((
                    hash,
                    Principal {
                        name: t.name.clone(),
                        role: t.role,
                        field: t.field.clone(),
                        robots: t.robots.clone(),
                    },
                ))
            })
            .collect();
        Self { entries }
    }

    /// No tokens configured: every caller is `Principal::open()`.
    pub fn is_open(&self) -> bool {
        self.entries.is_empty()
    }

    /// The principal of a bare token. Every configured hash is compared in constant
    /// time, so the time taken says nothing about which entry (nearly) matched.
    pub fn authenticate(&self, bearer: &str) -> Result<Principal, AuthError> {
        let presented: [u8; 32] = Sha256::digest(bearer.as_bytes()).into();
        let mut found = None;
        for (hash, principal) in &self.entries {
            if bool::from(hash.ct_eq(&presented)) {
                found = Some(principal);
            }
        }
        found.cloned().ok_or(AuthError::Unknown)
    }

    /// The principal of a request from its `authorization` header value (gRPC
    /// metadata or HTTP alike): `Bearer TOKEN`. With no tokens configured every
    /// request is `Principal::open()`.
    pub fn authenticate_header(&self, authorization: Option<&str>) -> Result<Principal, AuthError> {
        if self.is_open() {
            return Ok(Principal::open());
        }
        let value = authorization.ok_or(AuthError::Missing)?.trim();
        let (scheme, token) = value.split_once(' ').ok_or(AuthError::Malformed)?;
        let token = token.trim();
        if !scheme.eq_ignore_ascii_case("bearer") || token.is_empty() {
            return Err(AuthError::Malformed);
        }
        self.authenticate(token)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(entries: &[(&str, Role, &str, Option<&str>)]) -> AuthConfig {
        AuthConfig {
            allow_unauthenticated: false,
            tokens: entries
                .iter()
                .map(|(name, role, token, field)| TokenEntry {
                    name: name.to_string(),
                    role: *role,
                    sha256: hash_token(token),
                    field: field.map(str::to_string),
                    robots: Vec::new(),
                })
                .collect(),
        }
    }

    #[test]
    fn hash_is_sha256_hex() {
        // FIPS 180-2 test vector.
        assert_eq!(
            hash_token("abc"),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
    }

    #[test]
    fn bearer_header_maps_to_its_principal() {
        let c = config(&[
            ("boss", Role::Admin, "s3cret", None),
            ("r1", Role::Robot, "robot-token", Some("home")),
        ]);
        c.validate().unwrap();
        let t = Tokens::new(&c);
        let p = t.authenticate_header(Some("Bearer robot-token")).unwrap();
        assert_eq!((p.name.as_str(), p.role), ("r1", Role::Robot));
        assert_eq!(p.field.as_deref(), Some("home"));
        assert_eq!(
            t.authenticate_header(Some("bearer  s3cret ")).unwrap().role,
            Role::Admin
        );
        assert_eq!(t.authenticate_header(None), Err(AuthError::Missing));
        assert_eq!(
            t.authenticate_header(Some("Basic s3cret")),
            Err(AuthError::Malformed)
        );
        assert_eq!(
            t.authenticate_header(Some("s3cret")),
            Err(AuthError::Malformed)
        );
        assert_eq!(
            t.authenticate_header(Some("Bearer s3cre")),
            Err(AuthError::Unknown)
        );
        // The stored value is the hash, not the token.
        assert_eq!(
            t.authenticate_header(Some(&format!("Bearer {}", hash_token("s3cret")))),
            Err(AuthError::Unknown)
        );
    }

    #[test]
    fn no_tokens_means_open() {
        let t = Tokens::new(&AuthConfig::default());
        assert!(t.is_open());
        assert_eq!(t.authenticate_header(None).unwrap(), Principal::open());
    }

    #[test]
    fn bad_entries_are_refused() {
        let mut c = config(&[("r", Role::Robot, "x", None)]);
        assert!(c.validate().unwrap_err().contains("needs `field`"));
        c.tokens[0].field = Some("f".into());
        c.tokens[0].sha256 = "abc".into();
        assert!(c.validate().unwrap_err().contains("64 hex digits"));
        let c = config(&[("o", Role::Observer, "x", Some("f"))]);
        assert!(c.validate().unwrap_err().contains("only robot tokens"));
        let c = config(&[("a", Role::Admin, "x", None), ("a", Role::Admin, "y", None)]);
        assert!(c.validate().unwrap_err().contains("duplicate name"));
        let c = config(&[("a", Role::Admin, "x", None), ("b", Role::Admin, "x", None)]);
        assert!(c.validate().unwrap_err().contains("same token"));
    }
}

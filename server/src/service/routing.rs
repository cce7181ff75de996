//! The routing key (`x-locus-field` metadata) a proxy shards fields by: optional, but
//! when a call carries it, it must name the field the request names — a call routed by
//! one field and acting on another would land on a server that may not hold it.

use super::status::to_status;
use crate::error::LocusError;
use locus_field::ids::clip;
use locus_proto::ROUTING_HEADER;
use tonic::Status;
use tonic::metadata::MetadataMap;

/// The field named by the call's routing key, if it has one.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub(crate) struct RoutingKey(Option<String>);

impl RoutingKey {
    /// Reads the key; a value that is not visible ASCII is INVALID_ARGUMENT.
    pub(crate) fn from_metadata(metadata: &MetadataMap) -> Result<Self, Status> {
        match metadata.get(ROUTING_HEADER).map(|v| v.to_str()) {
            None => Ok(Self(None)),
            Some(Ok(field)) => Ok(Self(Some(field.to_string()))),
            Some(Err(_)) => Err(to_status(LocusError::invalid(
                ROUTING_HEADER,
                "metadata must be a field id in visible ASCII",
            ))),
        }
    }

    /// OK when the call has no key or its key names `field_id`.
    pub(crate) fn check(&self, field_id: &str) -> Result<(), Status> {
        match &self.0 {
            Some(key) if key != field_id => Err(to_status(LocusError::invalid(
                ROUTING_HEADER,
                format!(
                    "metadata names field '{}' but the request names '{}'",
                    clip(key),
                    clip(field_id)
                ),
            ))),
            _ => Ok(()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn key(value: Option<&str>) -> RoutingKey {
        let mut md = MetadataMap::new();
        if let Some(v) = value {
            md.insert(ROUTING_HEADER, v.parse().unwrap());
        }
        RoutingKey::from_metadata(&md).unwrap()
    }

    #[test]
    fn absent_key_allows_any_field_and_a_present_one_only_its_own() {
        assert!(key(None).check("a").is_ok());
        assert!(key(Some("a")).check("a").is_ok());
        let e = key(Some("a")).check("b").unwrap_err();
        assert_eq!(e.code(), tonic::Code::InvalidArgument);
        assert!(e.message().starts_with("x-locus-field:"), "{}", e.message());
        let long = "x".repeat(1000);
        let e = key(Some(&long)).check("b").unwrap_err();
        assert!(e.message().len() < 200, "{}", e.message().len());
    }
}

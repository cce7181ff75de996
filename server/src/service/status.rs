//! The one place where domain errors become gRPC status codes.

use crate::error::LocusError;
use tonic::Status;

/// INVALID_ARGUMENT, NOT_FOUND, ALREADY_EXISTS or RESOURCE_EXHAUSTED, with the message
/// naming the offending request field.
pub fn to_status(e: LocusError) -> Status {
    let message = e.to_string();
    match e {
        LocusError::InvalidArgument { .. } | LocusError::Frame(_) => {
            Status::invalid_argument(message)
        }
        LocusError::NotFound(_) => Status::not_found(message),
        LocusError::AlreadyExists(_) => Status::already_exists(message),
        LocusError::ResourceExhausted(_) => Status::resource_exhausted(message),
    }
}

/// A required message field was absent.
pub fn missing(field: &str) -> LocusError {
    LocusError::invalid(field, "is required")
}

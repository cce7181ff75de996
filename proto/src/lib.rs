//! Generated types and service stubs of the `locus.v1` gRPC API.
//!
//! The `.proto` file (`proto/locus/v1/locus.proto`) is the documentation of every
//! message: units, frames and valid ranges.

/// The `locus.v1` package.
pub mod v1 {
    #![allow(clippy::all, missing_docs)]
    tonic::include_proto!("locus.v1");
}

/// Encoded `FileDescriptorSet` of `locus.v1`, for gRPC server reflection.
pub const FILE_DESCRIPTOR_SET: &[u8] =
    include_bytes!(concat!(env!("OUT_DIR"), "/locus_descriptor.bin"));

pub mod convert;

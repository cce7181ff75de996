//! Compiles `locus/v1/locus.proto` with protox (pure Rust), so no system protoc is needed,
//! and writes the encoded descriptor set for gRPC server reflection; likewise the
//! Foxglove schemas recordings use (`foxglove/scene.proto`), whose descriptor set
//! (with the Google well-known types it imports) is embedded in each MCAP schema.

use prost::Message;
use std::path::PathBuf;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let proto = "locus/v1/locus.proto";
    println!("cargo:rerun-if-changed={proto}");
    let descriptors = protox::compile([proto], ["."])?;
    let out_dir = PathBuf::from(std::env::var("OUT_DIR")?);
    std::fs::write(
        out_dir.join("locus_descriptor.bin"),
        descriptors.encode_to_vec(),
    )?;
    tonic_prost_build::configure()
        .build_client(true)
        .build_server(true)
        // The HTTP monitor's feed sends the same World messages as JSON.
        .type_attribute(".", "#[derive(serde::Serialize)]")
        // Small per-call buffers: thousands of robot streams stay cheap.
        .codec_path("crate::codec::SmallBufferCodec")
        .compile_fds(descriptors)?;

    let foxglove = "foxglove/scene.proto";
    println!("cargo:rerun-if-changed={foxglove}");
    let descriptors = protox::compile([foxglove], ["."])?;
    std::fs::write(
        out_dir.join("foxglove_descriptor.bin"),
        descriptors.encode_to_vec(),
    )?;
    tonic_prost_build::configure()
        .build_client(false)
        .build_server(false)
        .compile_fds(descriptors)?;
    Ok(())
}

//! Generates the gRPC code from proto/ with protox (no system protoc) and keeps the file
//! descriptor set for server reflection.
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)] // build script: failing loudly is right

fn main() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../proto");
    let file = root.join("mirrorview/v1/mirrorview.proto");
    println!("cargo:rerun-if-changed={}", file.display());
    let fds = protox::compile([&file], [&root]).expect("compiling proto/mirrorview/v1/mirrorview.proto");
    let out = std::path::PathBuf::from(std::env::var("OUT_DIR").expect("OUT_DIR"));
    let bytes = prost::Message::encode_to_vec(&fds);
    std::fs::write(out.join("mirrorview_descriptor.bin"), bytes).expect("writing the descriptor set");
    tonic_prost_build::configure()
        .build_client(true)
        .build_server(true)
        .bytes(".mirrorview.v1.Frame.data")
        .compile_fds(fds)
        .expect("generating code");
}

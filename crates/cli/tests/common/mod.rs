//! What the CLI's integration tests share: the repository's files and `mirrorview serve` as a
//! child process on a free loopback port.
#![allow(dead_code, clippy::unwrap_used, clippy::expect_used)] // each test uses a part; failures are the report

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

use mirrorview_service::proto::mirrorview_client::MirrorviewClient;

pub const BIN: &str = env!("CARGO_BIN_EXE_mirrorview");

/// A file of the repository, by its path from the top.
pub fn repo(rel: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..").join(rel)
}

/// A running `mirrorview serve`, killed when dropped.
pub struct Server {
    pub child: Child,
    /// `http://127.0.0.1:PORT`
    pub addr: String,
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Server {
    /// `mirrorview serve --config cfg` on a free loopback port, once it says it is listening.
    pub fn start(cfg: &Path) -> Server {
        let mut child = Command::new(BIN)
            .args(["serve", "--listen", "127.0.0.1:0", "--config"])
            .arg(cfg)
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let mut lines = BufReader::new(child.stderr.take().unwrap()).lines();
        let addr = loop {
            let line = lines.next().expect("serve exited before listening").unwrap();
            if let Some(rest) = line.strip_prefix("mirrorview: serving on ") {
                break rest.split_whitespace().next().unwrap().to_owned();
            }
        };
        // Keep draining its log so it never blocks on a full pipe.
        std::thread::spawn(move || for _ in lines {});
        Server { child, addr: format!("http://{addr}") }
    }

    /// A gRPC client of it that takes raw RGB8 frames of any size the tests use.
    pub async fn client(&self) -> MirrorviewClient<tonic::transport::Channel> {
        MirrorviewClient::connect(self.addr.clone()).await.unwrap().max_decoding_message_size(16 << 20)
    }
}

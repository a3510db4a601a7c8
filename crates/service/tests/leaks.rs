//! 200 connect/disconnect cycles and a disconnect mid-stream leak nothing: no stream, no
//! channel, no memory. Its own test binary, so no other test's server shares the process RSS.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a failed expectation is the report

mod common;

use common::{req, start, wait_until};
use mirrorview_service::proto::mirrorview_client::MirrorviewClient;

fn rss_kib() -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .unwrap()
        .lines()
        .find(|l| l.starts_with("VmRSS:"))
        .and_then(|l| l.split_whitespace().nth(1)?.parse().ok())
        .unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn disconnects_and_200_cycles_leak_nothing() {
    let s = start(60).await;
    // Disconnect mid-stream: the server notices and frees the stream.
    {
        let mut c = MirrorviewClient::connect(s.addr.clone()).await.unwrap();
        let mut st = c.stream_frames(req("panorama")).await.unwrap().into_inner();
        st.message().await.unwrap().unwrap();
        assert_eq!(s.probe.client_count(), 1);
    }
    wait_until(|| s.probe.client_count() == 0 && s.probe.channel_count() == 0).await;
    let mut rss_after_warmup = 0;
    for k in 0..200 {
        let mut c = MirrorviewClient::connect(s.addr.clone()).await.unwrap();
        let view = ["panorama", "auto", "reverse", "blindspot-left"][k % 4];
        let mut st = c.stream_frames(req(view)).await.unwrap().into_inner();
        st.message().await.unwrap().unwrap();
        drop(st);
        drop(c);
        if k == 19 {
            wait_until(|| s.probe.client_count() == 0).await;
            rss_after_warmup = rss_kib();
        }
    }
    wait_until(|| s.probe.client_count() == 0 && s.probe.channel_count() == 0).await;
    let grown = rss_kib().saturating_sub(rss_after_warmup);
    // Measured alone: +150 KiB over 380 cycles. A leak of one encoded frame per cycle (≥ 20 KB)
    // would show ≥ 3.6 MB over these 180; a leaked map (1.4 MB) ≥ 250 MB.
    assert!(grown < 3 * 1024, "RSS grew by {grown} KiB over 180 cycles");
    s.shutdown().await;
}

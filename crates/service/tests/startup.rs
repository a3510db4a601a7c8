//! Start-up errors: an error after the parts are made stops what was started. Its own test
//! binary (one test), so that the threads it counts are its own.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a failed expectation is the report

mod common;

use std::time::Duration;

use common::*;
use mirrorview_service::Service;
use tokio::net::TcpListener;

/// An error after the parts are made (here the web display's port is taken) is returned naming
/// the setting, at once, and leaves no capture thread running.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_taken_web_port_is_a_named_error_and_leaves_no_thread() {
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let mut cfg = config(10);
    cfg.service.web = Some(mirrorview_service::WebSection::on(&taken.local_addr().unwrap().to_string()));
    let svc = Service::new(&cfg).unwrap();
    let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let t0 = std::time::Instant::now();
    let e = tokio::time::timeout(Duration::from_secs(10), svc.serve(listener, std::future::pending()))
        .await
        .expect("serve returned")
        .unwrap_err()
        .to_string();
    // The bound: the failed bind is the first thing serve does after its checks, so this
    // measures no work (microseconds), only that nothing waits before giving up.
    assert!(t0.elapsed() < Duration::from_secs(1), "serve took {:?} to give up", t0.elapsed());
    assert!(e.contains("service.web.listen") && e.contains("binding the web display"), "{e}");
    let capture_threads = std::fs::read_dir("/proc/self/task")
        .unwrap()
        .filter_map(|t| std::fs::read_to_string(t.ok()?.path().join("comm")).ok())
        .filter(|c| c.starts_with("mirrorview-capt"))
        .count();
    assert_eq!(capture_threads, 0, "capture threads left running");
}

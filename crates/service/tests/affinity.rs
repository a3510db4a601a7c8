//! `[service] pin_restore_threads`: each restore thread bound to one CPU of the allowed set, read
//! back from the kernel (`/proc/self/task/*/status`). A file of its own: no other test's service
//! (and its restore threads, of the same name) runs in this process.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a failed expectation is the report

mod common;

use std::time::{Duration, Instant};

use common::*;
use mirrorview_service::proto::Encoding;
use mirrorview_service::Service;

/// A kernel CPU list ("0-3,6") as CPU numbers.
fn cpu_list(s: &str) -> Vec<usize> {
    s.trim()
        .split(',')
        .flat_map(|part| match part.split_once('-') {
            Some((a, b)) => (a.parse().unwrap()..=b.parse().unwrap()).collect::<Vec<usize>>(),
            None => vec![part.parse().unwrap()],
        })
        .collect()
}

fn allowed(status: &str) -> Vec<usize> {
    let line = status.lines().find_map(|l| l.strip_prefix("Cpus_allowed_list:")).unwrap();
    cpu_list(line)
}

/// The CPUs each live restore thread may run on (comm is cut to 15 bytes: `mirrorview-rest`).
fn restore_threads() -> Vec<Vec<usize>> {
    let mut out = Vec::new();
    for t in std::fs::read_dir("/proc/self/task").unwrap().flatten() {
        // A thread may end between the listing and the reads.
        let (Ok(comm), Ok(status)) = (
            std::fs::read_to_string(t.path().join("comm")),
            std::fs::read_to_string(t.path().join("status")),
        ) else {
            continue;
        };
        if comm.trim_end() == "mirrorview-rest" {
            out.push(allowed(&status));
        }
    }
    out
}

/// Polls `restore_threads()` until `ok` holds (the pool's threads start, pin themselves and end
/// on their own time); the last reading either way.
fn settle(ok: impl Fn(&[Vec<usize>]) -> bool) -> Vec<Vec<usize>> {
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        let now = restore_threads();
        if ok(&now) || Instant::now() > deadline {
            return now;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn restore_threads_pinned_one_cpu_each_or_left_to_the_kernel() {
    let process = allowed(&std::fs::read_to_string("/proc/self/status").unwrap());
    assert!(!process.is_empty());
    // One thread more than the CPUs: thread K on the K-th allowed CPU, the last one again on the
    // first.
    let mut cfg = config(20);
    assert!(cfg.service.pin_restore_threads, "on by default");
    cfg.service.restore_threads = process.len() as u32 + 1;
    let mut want: Vec<Vec<usize>> = process.iter().map(|&c| vec![c]).collect();
    want.push(vec![process[0]]);
    want.sort();
    let sorted = |v: &[Vec<usize>]| {
        let mut v = v.to_vec();
        v.sort();
        v
    };
    let mut s = start_with(&cfg).await;
    let got = settle(|now| sorted(now) == want);
    assert_eq!(sorted(&got), want, "pinned: each restore thread on one CPU of {process:?}");
    // Pinned, it still streams.
    let mut a = s.frames("panorama", Encoding::Jpeg).await;
    let f = until(&mut a, |_| true).await;
    until(&mut a, |g| g.sequence > f.sequence).await;
    s.shutdown().await;
    drop(a);
    let gone = settle(|now| now.is_empty());
    assert!(gone.is_empty(), "the pool's threads end with the service: {gone:?}");

    // Off: every thread may run on every CPU the process may.
    let mut cfg = config(20);
    cfg.service.pin_restore_threads = false;
    let svc = Service::new(&cfg).unwrap();
    let n = svc.restore_threads();
    let got = settle(|now| now.len() == n);
    assert_eq!(got, vec![process.clone(); n], "unpinned");
}

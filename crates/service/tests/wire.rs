//! The wire contract stays compatible: the compiled `mirrorview.v1` descriptor (what the server
//! serves and reflects) is compared with the committed listing proto/mirrorview/v1/wire-contract.lock.
//! A field, enum value or RPC of the listing must keep its number, name, label and type; one that
//! goes away must have its number and name reserved; nothing reserved may be un-reserved. What is
//! new must be added to the listing (reviewed like any contract change):
//! `MIRRORVIEW_UPDATE_WIRE_CONTRACT=1 cargo test -p mirrorview-service --test wire` rewrites it,
//! and only when the change is compatible.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a failed expectation is the report

use std::collections::BTreeMap;

use prost::Message;
use prost_types::field_descriptor_proto::{Label, Type};
use prost_types::{DescriptorProto, FileDescriptorSet};

/// key → value, e.g. `field mirrorview.v1.Frame #1` → `sequence optional uint64`.
type Listing = BTreeMap<String, String>;

fn lock_path() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../proto/mirrorview/v1/wire-contract.lock")
}

fn message(prefix: &str, m: &DescriptorProto, out: &mut Listing) {
    let name = format!("{prefix}.{}", m.name());
    for f in &m.field {
        let ty = match f.r#type() {
            Type::Message | Type::Enum => f.type_name().trim_start_matches('.').to_owned(),
            t => t.as_str_name().trim_start_matches("TYPE_").to_ascii_lowercase(),
        };
        let label = match f.label() {
            Label::Repeated => "repeated",
            _ if f.proto3_optional() => "optional",
            _ => "singular",
        };
        out.insert(format!("field {name} #{}", f.number()), format!("{} {label} {ty}", f.name()));
    }
    for r in &m.reserved_range {
        for n in r.start()..r.end() {
            out.insert(format!("reserved {name} #{n}"), String::new());
        }
    }
    for r in &m.reserved_name {
        out.insert(format!("reserved {name} name {r}"), String::new());
    }
    for e in &m.enum_type {
        for v in &e.value {
            out.insert(format!("value {name}.{} #{}", e.name(), v.number()), v.name().to_owned());
        }
    }
    for nested in &m.nested_type {
        message(&name, nested, out);
    }
}

/// The listing of the compiled descriptor set (or, to write the listing of another version of the
/// proto, of the `FileDescriptorSet` file named by `MIRRORVIEW_WIRE_DESCRIPTOR`, e.g. from
/// `python -m grpc_tools.protoc --descriptor_set_out=F`).
fn current() -> Listing {
    let bytes = match std::env::var_os("MIRRORVIEW_WIRE_DESCRIPTOR") {
        Some(f) => std::fs::read(f).unwrap(),
        None => mirrorview_service::proto::FILE_DESCRIPTOR_SET.to_vec(),
    };
    let fds = FileDescriptorSet::decode(bytes.as_slice()).unwrap();
    let mut out = Listing::new();
    for file in fds.file.iter().filter(|f| f.package() == "mirrorview.v1") {
        let pkg = file.package();
        for m in &file.message_type {
            message(pkg, m, &mut out);
        }
        for e in &file.enum_type {
            for v in &e.value {
                out.insert(format!("value {pkg}.{} #{}", e.name(), v.number()), v.name().to_owned());
            }
            for r in &e.reserved_range {
                // Enum reserved ranges are inclusive.
                for n in r.start()..=r.end() {
                    out.insert(format!("reserved {pkg}.{} #{n}", e.name()), String::new());
                }
            }
        }
        for s in &file.service {
            for m in &s.method {
                let stream = |b: bool| if b { "stream " } else { "" };
                out.insert(
                    format!("rpc {pkg}.{}.{}", s.name(), m.name()),
                    format!(
                        "({}{}) returns ({}{})",
                        stream(m.client_streaming()),
                        m.input_type().trim_start_matches('.'),
                        stream(m.server_streaming()),
                        m.output_type().trim_start_matches('.')
                    ),
                );
            }
        }
    }
    out
}

fn parse(text: &str) -> Listing {
    text.lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        .map(|l| match l.split_once(" = ") {
            Some((k, v)) => (k.to_owned(), v.to_owned()),
            None => (l.to_owned(), String::new()),
        })
        .collect()
}

fn render(l: &Listing) -> String {
    let mut s = String::from(
        "# The mirrorview.v1 wire contract, checked by crates/service/tests/wire.rs against the compiled\n\
         # proto. Regenerate (compatible changes only):\n\
         # MIRRORVIEW_UPDATE_WIRE_CONTRACT=1 cargo test -p mirrorview-service --test wire\n",
    );
    for (k, v) in l {
        if v.is_empty() {
            s += &format!("{k}\n");
        } else {
            s += &format!("{k} = {v}\n");
        }
    }
    s
}

/// Incompatible changes from `old` to `new`, each named.
fn breaks(old: &Listing, new: &Listing) -> Vec<String> {
    let mut out = Vec::new();
    for (k, v) in old {
        match new.get(k) {
            Some(nv) if nv == v => {}
            Some(nv) => out.push(format!("{k}: was `{v}`, now `{nv}`")),
            None if k.starts_with("field ") => {
                // Gone: its number and its name must be reserved.
                let (msg, num) = k["field ".len()..].rsplit_once(' ').unwrap();
                let name = v.split(' ').next().unwrap();
                let num_ok = new.contains_key(&format!("reserved {msg} {num}"));
                let name_ok = new.contains_key(&format!("reserved {msg} name {name}"));
                if !(num_ok && name_ok) {
                    out.push(format!(
                        "{k} ({name}) removed without `reserved {};` and `reserved \"{name}\";`",
                        &num[1..]
                    ));
                }
            }
            None if k.starts_with("value ") => {
                let (en, num) = k["value ".len()..].rsplit_once(' ').unwrap();
                if !new.contains_key(&format!("reserved {en} {num}")) {
                    out.push(format!("{k} ({v}) removed without reserving its number"));
                }
            }
            None => out.push(format!("{k} removed")),
        }
    }
    // A field's name must not come back under another number (JSON and text formats use names).
    let names = |l: &Listing| -> BTreeMap<(String, String), String> {
        l.iter()
            .filter_map(|(k, v)| {
                let (msg, num) = k.strip_prefix("field ")?.rsplit_once(' ')?;
                Some(((msg.to_owned(), v.split(' ').next()?.to_owned()), num.to_owned()))
            })
            .collect()
    };
    let (on, nn) = (names(old), names(new));
    for ((msg, name), num) in &nn {
        if let Some(was) = on.get(&(msg.clone(), name.clone())) {
            if was != num {
                out.push(format!("field {msg}.{name} moved from {was} to {num}"));
            }
        }
    }
    out
}

#[test]
fn the_wire_contract_is_compatible_with_the_committed_one() {
    let now = current();
    let committed = std::fs::read_to_string(lock_path()).unwrap_or_default();
    let old = parse(&committed);
    let broken = breaks(&old, &now);
    assert!(broken.is_empty(), "incompatible changes to mirrorview.v1:\n{}", broken.join("\n"));
    let added: Vec<&String> = now.keys().filter(|k| !old.contains_key(*k)).collect();
    if std::env::var_os("MIRRORVIEW_UPDATE_WIRE_CONTRACT").is_some() {
        std::fs::write(lock_path(), render(&now)).unwrap();
        return;
    }
    assert!(
        added.is_empty(),
        "new in mirrorview.v1, not in proto/mirrorview/v1/wire-contract.lock (compatible; add them with \
         MIRRORVIEW_UPDATE_WIRE_CONTRACT=1 cargo test -p mirrorview-service --test wire):\n{}",
        added.iter().map(|k| format!("{k} = {}", now[*k])).collect::<Vec<_>>().join("\n")
    );
}

/// The check itself, on the real contract with one change at a time: each incompatible change is
/// caught and named, the compatible ones are not.
#[test]
fn each_kind_of_incompatible_change_is_caught() {
    let base = current();
    let key = "field mirrorview.v1.Frame #1".to_string();
    assert_eq!(base[&key], "sequence singular uint64", "the listing's form");
    assert!(breaks(&base, &base).is_empty());
    let with = |f: &dyn Fn(&mut Listing)| {
        let mut l = base.clone();
        f(&mut l);
        breaks(&base, &l)
    };
    // Retyped, renamed, made repeated.
    for v in ["sequence singular uint32", "seq singular uint64", "sequence repeated uint64"] {
        let b = with(&|l| {
            l.insert(key.clone(), v.into());
        });
        assert_eq!(b.len(), 1, "{v}: {b:?}");
    }
    // Renumbered: the old number is gone unreserved and the name moved.
    let b = with(&|l| {
        let v = l.remove(&key).unwrap();
        l.insert("field mirrorview.v1.Frame #99".into(), v);
    });
    assert!(
        b.iter().any(|e| e.contains("removed without"))
            && b.iter().any(|e| e.contains("moved from #1 to #99")),
        "{b:?}"
    );
    // Removed with its number reserved but not its name; then with both.
    let b = with(&|l| {
        l.remove(&key);
        l.insert("reserved mirrorview.v1.Frame #1".into(), String::new());
    });
    assert_eq!(b.len(), 1, "{b:?}");
    let b = with(&|l| {
        l.remove(&key);
        l.insert("reserved mirrorview.v1.Frame #1".into(), String::new());
        l.insert("reserved mirrorview.v1.Frame name sequence".into(), String::new());
    });
    assert!(b.is_empty(), "{b:?}");
    // An enum value renumbered, an RPC made unary, an RPC removed.
    let b = with(&|l| {
        l.insert("value mirrorview.v1.Encoding #1".into(), "ENCODING_OTHER".into());
    });
    assert_eq!(b.len(), 1, "{b:?}");
    let rpc = base.keys().find(|k| k.starts_with("rpc ") && base[*k].contains("stream")).unwrap().clone();
    let b = with(&|l| {
        let v = l[&rpc].replace("stream ", "");
        l.insert(rpc.clone(), v);
    });
    assert_eq!(b.len(), 1, "{b:?}");
    let b = with(&|l| {
        l.remove(&rpc);
    });
    assert_eq!(b, [format!("{rpc} removed")]);
    // Added fields are compatible.
    let b = with(&|l| {
        l.insert("field mirrorview.v1.Frame #1000".into(), "extra singular string".into());
    });
    assert!(b.is_empty());
    // The committed listing round-trips through its text form.
    assert_eq!(parse(&render(&base)), base);
}

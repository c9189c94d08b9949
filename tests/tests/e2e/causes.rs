//! Robustness, round three (issue 26): errors name the real cause. TLS files that cannot work
//! (a key that is not the certificate's, garbage or empty PEM, a key that cannot be read, an
//! expired certificate) are reported at once naming the file, by the router and by the
//! processes that connect to it, instead of "cannot reach … Timeout!" after the whole
//! timeout; a pipeline that needs no vocabulary does not need a `vocabulary` role; a words or
//! score node given a robust map says it needs a thesis map; a damaged manifest says how to
//! recover, and the recovery works.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use crate::zenoh_common::*;
use larc_e2e::*;

/// A self-signed certificate authority, and certificates for `localhost` it signed with their
/// keys: a valid one, another key, and an expired certificate.
struct Pki {
    ca: PathBuf,
    cert: PathBuf,
    key: PathBuf,
    /// Another key, of another certificate.
    other_key: PathBuf,
    expired_cert: PathBuf,
    expired_key: PathBuf,
}

fn pki(dir: &Path) -> Pki {
    let mut ca_params = rcgen::CertificateParams::new(Vec::<String>::new()).unwrap();
    ca_params.is_ca = rcgen::IsCa::Ca(rcgen::BasicConstraints::Unconstrained);
    ca_params
        .distinguished_name
        .push(rcgen::DnType::CommonName, "larc test ca");
    let ca_key = rcgen::KeyPair::generate().unwrap();
    let ca_cert = ca_params.self_signed(&ca_key).unwrap();
    let issuer = rcgen::Issuer::new(ca_params, ca_key);
    let write = |name: &str, text: String| {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p
    };
    let ca = write("ca.pem", ca_cert.pem());
    let make = |expired: bool| {
        let mut params = rcgen::CertificateParams::new(vec!["localhost".to_owned()]).unwrap();
        if expired {
            params.not_before = rcgen::date_time_ymd(2020, 1, 1);
            params.not_after = rcgen::date_time_ymd(2021, 1, 1);
        }
        let key = rcgen::KeyPair::generate().unwrap();
        let cert = params.signed_by(&key, &issuer).unwrap();
        (cert.pem(), key.serialize_pem())
    };
    let (cert, key) = make(false);
    let (_, other) = make(false);
    let (expired_cert, expired_key) = make(true);
    Pki {
        ca,
        cert: write("process.pem", cert),
        key: write("process.key", key),
        other_key: write("other.key", other),
        expired_cert: write("expired.pem", expired_cert),
        expired_key: write("expired.key", expired_key),
    }
}

/// `larc ARGS` that must fail within `limit`; its stderr.
fn fails_fast(args: &[String], limit: Duration) -> String {
    let t = Instant::now();
    let err = larc(args).failure();
    assert!(
        t.elapsed() < limit,
        "took {:?} to fail (the connect timeout was not what it waited for): {err}",
        t.elapsed()
    );
    err
}

/// Every TLS file problem is named at once, by a router (which would otherwise listen without
/// a word) and by a process that connects (which would otherwise report "cannot reach …" after
/// its whole connect timeout, here 30 s).
#[test]
fn tls_files_that_cannot_work_are_named_at_once_by_the_router_and_its_clients() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let k = pki(dir);
    let garbage = dir.join("garbage.pem");
    std::fs::write(&garbage, "this is not a certificate\n").unwrap();
    let empty = dir.join("empty.pem");
    std::fs::write(&empty, "").unwrap();
    let folder = dir.join("a_folder.key");
    std::fs::create_dir(&folder).unwrap();
    let fifo = dir.join("fifo.key");
    assert!(
        std::process::Command::new("mkfifo")
            .arg(&fifo)
            .status()
            .unwrap()
            .success()
    );
    let s = |p: &Path| p.display().to_string();
    // (ca, cert, key, the file named, what is said of it)
    let cases: Vec<(&Path, &Path, &Path, &Path, &str)> = vec![
        (
            &k.ca,
            &k.cert,
            &k.other_key,
            &k.other_key,
            "is not the private key of the certificate",
        ),
        (&k.ca, &k.cert, &garbage, &garbage, "no private key in it"),
        (&k.ca, &k.cert, &empty, &empty, "the file is empty"),
        (&k.ca, &garbage, &k.key, &garbage, "no certificate in it"),
        (&empty, &k.cert, &k.key, &empty, "no certificate in it"),
        (&k.ca, &k.cert, &k.cert, &k.cert, "it holds CERTIFICATE"),
        (&k.ca, &k.cert, &folder, &folder, "a folder, not a PEM file"),
        (&k.ca, &k.cert, &fifo, &fifo, "a FIFO"),
        (
            &k.ca,
            &k.expired_cert,
            &k.expired_key,
            &k.expired_cert,
            "expired on",
        ),
    ];
    for (ca, cert, key, named, what) in &cases {
        let ep = format!("tls/localhost:{}", free_port());
        let tls = vec![
            "--tls-ca".to_owned(),
            s(ca),
            "--tls-cert".to_owned(),
            s(cert),
            "--tls-key".to_owned(),
            s(key),
        ];
        let mut router = vec!["router".to_owned(), "--listen".into(), ep.clone()];
        router.extend(["--duration".into(), "20".into()]);
        router.extend(tls.clone());
        let err = fails_fast(&router, Duration::from_secs(10));
        assert!(
            err.contains(&s(named)) && err.contains(what),
            "router, {}: {err}",
            s(named)
        );
        // A process connecting with them (it would fail on the map only after connecting).
        let mut localize = vec![
            "localize".to_owned(),
            "--map".into(),
            s(&dir.join("no_map_needed")),
            "--connect".into(),
            ep.clone(),
            "--connect-timeout".into(),
            "30".into(),
        ];
        localize.extend(tls);
        let err = fails_fast(&localize, Duration::from_secs(10));
        assert!(
            err.contains(&s(named)) && err.contains(what) && !err.contains("cannot reach"),
            "localize, {}: {err}",
            s(named)
        );
    }
    // The same files in a Zenoh configuration file are checked too.
    let config = dir.join("zenoh.json5");
    std::fs::write(
        &config,
        format!(
            "{{ transport: {{ link: {{ tls: {{ root_ca_certificate: {:?}, listen_certificate: {:?}, listen_private_key: {:?}, enable_mtls: true }} }} }} }}",
            s(&k.ca),
            s(&k.cert),
            s(&k.other_key)
        ),
    )
    .unwrap();
    let ep = format!("tls/localhost:{}", free_port());
    let err = fails_fast(
        &[
            "router".into(),
            "--zenoh-config".into(),
            s(&config),
            "--listen".into(),
            ep,
            "--duration".into(),
            "20".into(),
        ],
        Duration::from_secs(10),
    );
    assert!(
        err.contains(&s(&k.other_key)) && err.contains("is not the private key"),
        "{err}"
    );
}

/// The robust and baseline profiles train no vocabulary, so their pipeline files need no
/// `vocabulary` role; a profile that does need it says so.
#[test]
fn a_pipeline_that_trains_no_vocabulary_needs_no_vocabulary_role() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    for profile in ["robust", "baseline", "thesis"] {
        let text = format!(
            "profile = \"{profile}\"\n[inputs.day_left]\npath = \"{}\"\nend = \"+3.8\"\n[inputs.day_right]\npath = \"{}\"\nend = \"+3.8\"\n[roles]\nreference = [\"day_left\"]\nqueries = [\"day_right\"]\n",
            fixture("gardens_point_day_left.mcap").display(),
            fixture("gardens_point_day_right.mcap").display()
        );
        let p = dir.join(format!("{profile}.toml"));
        std::fs::write(&p, text).unwrap();
        let out = dir.join(profile);
        let r = larc([
            "run".as_ref(),
            p.as_os_str(),
            "--out".as_ref(),
            out.as_os_str(),
            "-q".as_ref(),
        ]);
        if profile == "thesis" {
            let err = r.failure();
            assert!(
                err.contains("[roles] needs `vocabulary` traversals")
                    && !err.contains("missing field"),
                "{err}"
            );
            assert!(!out.exists());
        } else {
            r.success();
            assert!(out.join("metrics.json").is_file(), "{profile}");
        }
    }
}

/// A words or score node given a robust map (which has no vocabulary or TF-IDF index) says
/// that it needs a thesis map, before it opens anything.
#[test]
fn a_words_or_score_node_with_a_robust_map_says_it_needs_a_thesis_map() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let pipeline = write_pipeline_with_profile(dir, Some(3.8), "robust");
    local_run(dir, &pipeline, "map");
    for stage in ["words", "score"] {
        let err = larc_in(
            dir,
            [
                "node",
                stage,
                "--run",
                "x",
                "--map",
                "map",
                "--listen",
                &endpoint(),
            ],
        )
        .failure();
        assert!(
            err.contains("needs a thesis map")
                && err.contains("profile robust")
                && !err.contains("No such file"),
            "{stage}: {err}"
        );
    }
}

/// A damaged `manifest.json` (truncated, garbage, emptied) blocks a rerun with the file named
/// and how to recover; doing what it says recovers the folder, to the tables of a clean run.
#[test]
fn a_damaged_manifest_says_how_to_recover_and_the_recovery_works() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let pipeline = write_pipeline_with_profile(dir, Some(3.8), "robust");
    local_run(dir, &pipeline, "clean");
    local_run(dir, &pipeline, "run");
    let manifest = dir.join("run/manifest.json");
    let text = std::fs::read(&manifest).unwrap();
    for damaged in [
        &text[..text.len() / 2],
        b"garbage".as_slice(),
        b"".as_slice(),
    ] {
        std::fs::write(&manifest, damaged).unwrap();
        let err = larc_in(
            dir,
            ["run", pipeline.to_str().unwrap(), "--out", "run", "-q"],
        )
        .failure();
        assert!(
            err.contains("manifest.json")
                && err.contains("not a larc manifest")
                && err.contains("mv ")
                && err.contains("larc run"),
            "{err}"
        );
        let err = larc_in(dir, ["report", "run"]).failure();
        assert!(
            err.contains("not a larc manifest") && err.contains("mv "),
            "{err}"
        );
        // The recovery it names.
        std::fs::rename(&manifest, dir.join("run/manifest.json.damaged")).unwrap();
        larc_in(
            dir,
            ["run", pipeline.to_str().unwrap(), "--out", "run", "-q"],
        )
        .success();
        assert_same_tables(&dir.join("clean"), &dir.join("run"));
    }
}

//! The certificates and keys of a TLS configuration, checked when a process starts.
//!
//! Zenoh reads its TLS files only when a link is opened, and a link whose handshake fails is
//! retried until the connect timeout: a key that does not belong to its certificate, a file
//! that is not PEM or an expired certificate all surfaced as "cannot reach … Timeout!" after
//! the whole timeout, and a router with such files listened without a word. So every file the
//! configuration names (`transport/link/tls`: `root_ca_certificate`, `listen_certificate`,
//! `listen_private_key`, `connect_certificate`, `connect_private_key`) is read and checked
//! first, and the first problem is reported naming the file: unreadable, not PEM, no
//! certificate or key in it, a certificate that is expired or not yet valid, a key that is not
//! the certificate's.

use std::path::{Path, PathBuf};

use rustls::pki_types::pem::PemObject;
use rustls::pki_types::{CertificateDer, PrivateKeyDer};
use zenoh::Config;

use crate::{Error, Result};

/// The TLS files of a Zenoh configuration, by key (absent keys are `None`).
struct Files {
    ca: Option<PathBuf>,
    /// (certificate, key) pairs for listening and for connecting.
    pairs: Vec<(Option<PathBuf>, Option<PathBuf>, &'static str)>,
}

fn path_of(config: &Config, key: &str) -> Option<PathBuf> {
    let json = config.get_json(&format!("transport/link/tls/{key}")).ok()?;
    serde_json::from_str::<Option<String>>(&json)
        .ok()
        .flatten()
        .filter(|s| !s.is_empty())
        .map(PathBuf::from)
}

/// Checks every TLS file `config` names.
pub fn check(config: &Config) -> Result<()> {
    let files = Files {
        ca: path_of(config, "root_ca_certificate"),
        pairs: vec![
            (
                path_of(config, "listen_certificate"),
                path_of(config, "listen_private_key"),
                "listen",
            ),
            (
                path_of(config, "connect_certificate"),
                path_of(config, "connect_private_key"),
                "connect",
            ),
        ],
    };
    if let Some(ca) = &files.ca {
        certificates(
            ca,
            "the certificate authority (--tls-ca, root_ca_certificate)",
        )?;
    }
    for (cert, key, side) in &files.pairs {
        let certs = match cert {
            Some(c) => Some(certificates(
                c,
                &format!("this process's certificate (--tls-cert, {side}_certificate)"),
            )?),
            None => None,
        };
        let key_der = match key {
            Some(k) => Some(private_key(k)?),
            None => None,
        };
        if let (Some(certs), Some(key_der), Some(c), Some(k)) = (certs, key_der, cert, key) {
            key_matches(certs, key_der, c, k)?;
        }
    }
    Ok(())
}

/// The bytes of a file larc was given, or an error naming it.
fn read(path: &Path, what: &str) -> Result<Vec<u8>> {
    let cannot_read = |source| Error::ReadTlsFile {
        path: path.to_path_buf(),
        what: what.to_owned(),
        source,
    };
    let meta = std::fs::metadata(path).map_err(cannot_read)?;
    if !meta.is_file() {
        return Err(Error::TlsNotAFile {
            path: path.to_path_buf(),
            kind: larc_io::tables::file_kind(&meta),
            what: what.to_owned(),
        });
    }
    std::fs::read(path).map_err(cannot_read)
}

/// The PEM sections a file holds (`CERTIFICATE`, `PRIVATE KEY`, …), for messages.
fn sections(bytes: &[u8]) -> Vec<String> {
    String::from_utf8_lossy(bytes)
        .lines()
        .filter_map(|l| {
            l.trim()
                .strip_prefix("-----BEGIN ")
                .and_then(|r| r.strip_suffix("-----"))
                .map(str::to_owned)
        })
        .collect()
}

fn found(bytes: &[u8]) -> String {
    let s = sections(bytes);
    if bytes.iter().all(u8::is_ascii_whitespace) {
        "the file is empty".to_owned()
    } else if s.is_empty() {
        "it has no PEM section (-----BEGIN …-----)".to_owned()
    } else {
        format!("it holds {}", s.join(", "))
    }
}

/// The certificates of a PEM file, each parsed and valid now.
fn certificates(path: &Path, what: &str) -> Result<Vec<CertificateDer<'static>>> {
    let bytes = read(path, what)?;
    let certs: Vec<CertificateDer<'static>> = CertificateDer::pem_slice_iter(&bytes)
        .collect::<Result<_, _>>()
        .map_err(|source| Error::NotPem {
            path: path.to_path_buf(),
            what: what.to_owned(),
            source,
        })?;
    if certs.is_empty() {
        return Err(Error::NoCertificate {
            path: path.to_path_buf(),
            what: what.to_owned(),
            found: found(&bytes),
        });
    }
    let now = x509_parser::time::ASN1Time::now();
    for (i, der) in certs.iter().enumerate() {
        let (_, cert) =
            x509_parser::parse_x509_certificate(der.as_ref()).map_err(|source| Error::NotX509 {
                path: path.to_path_buf(),
                number: i + 1,
                what: what.to_owned(),
                source,
            })?;
        let v = cert.validity();
        let subject = cert.subject().to_string();
        if v.not_after < now {
            return Err(Error::CertificateExpired {
                path: path.to_path_buf(),
                subject,
                not_after: v.not_after,
                what: what.to_owned(),
            });
        }
        if v.not_before > now {
            return Err(Error::CertificateNotYetValid {
                path: path.to_path_buf(),
                subject,
                not_before: v.not_before,
                what: what.to_owned(),
            });
        }
    }
    Ok(certs)
}

/// The private key of a PEM file.
fn private_key(path: &Path) -> Result<PrivateKeyDer<'static>> {
    let what = "this process's private key (--tls-key)";
    let bytes = read(path, what)?;
    match PrivateKeyDer::from_pem_slice(&bytes) {
        Ok(k) => Ok(k),
        Err(rustls::pki_types::pem::Error::NoItemsFound) => Err(Error::NoPrivateKey {
            path: path.to_path_buf(),
            what,
            found: found(&bytes),
        }),
        Err(source) => Err(Error::NotPem {
            path: path.to_path_buf(),
            what: what.to_owned(),
            source,
        }),
    }
}

/// The key must be the certificate's: the public key derived from it must be the one the
/// certificate holds.
fn key_matches(
    certs: Vec<CertificateDer<'static>>,
    key: PrivateKeyDer<'static>,
    cert_path: &Path,
    key_path: &Path,
) -> Result<()> {
    let signing = rustls::crypto::ring::sign::any_supported_type(&key).map_err(|problem| {
        Error::UnusableKey {
            path: key_path.to_path_buf(),
            problem,
        }
    })?;
    match rustls::sign::CertifiedKey::new(certs, signing).keys_match() {
        Ok(()) => Ok(()),
        Err(rustls::Error::InconsistentKeys(rustls::InconsistentKeys::KeyMismatch)) => {
            Err(Error::KeyMismatch {
                cert: cert_path.to_path_buf(),
                key: key_path.to_path_buf(),
            })
        }
        // A key whose public half cannot be derived is left to the handshake.
        Err(rustls::Error::InconsistentKeys(_)) => Ok(()),
        Err(source) => Err(Error::CertifiedKey {
            cert: cert_path.to_path_buf(),
            key: key_path.to_path_buf(),
            source,
        }),
    }
}

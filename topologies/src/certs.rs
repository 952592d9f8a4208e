//! `dmcm certs`: a certificate authority, a router certificate and one client certificate
//! per name, for zenoh's TLS and mutual TLS. A client certificate's common name is the
//! identity that access-control roles name (`cert_common_names`).

use rcgen::{
    BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, Issuer, KeyPair, KeyUsagePurpose,
};
use std::path::{Path, PathBuf};
use time::{Duration, OffsetDateTime};

#[derive(Debug, thiserror::Error)]
pub enum CertError {
    #[error("{0} exists already: certificates are never overwritten (choose another --out)")]
    Exists(PathBuf),
    #[error("invalid name `{0}` for a certificate: use letters, digits, `_`, `-` and `.` only")]
    BadName(String),
    #[error("`{0}` is named twice")]
    Twice(String),
    #[error("making a certificate: {0}")]
    Rcgen(#[from] rcgen::Error),
    #[error("writing {path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
}

/// The files one call writes, by role.
#[derive(Debug, serde::Serialize)]
pub struct CertFiles {
    pub ca: PathBuf,
    pub ca_key: PathBuf,
    pub router: (PathBuf, PathBuf),
    pub clients: Vec<(String, PathBuf, PathBuf)>,
}

fn check(name: &str) -> Result<(), CertError> {
    if dmcm_common::topics::is_valid_name(name) {
        Ok(())
    } else {
        Err(CertError::BadName(name.to_string()))
    }
}

fn params(names: Vec<String>, common_name: &str, days: u32) -> Result<CertificateParams, CertError> {
    let mut p = CertificateParams::new(names)?;
    p.distinguished_name.push(DnType::CommonName, common_name);
    // A day of slack for clocks that differ between machines.
    p.not_before = OffsetDateTime::now_utc() - Duration::days(1);
    p.not_after = OffsetDateTime::now_utc() + Duration::days(i64::from(days));
    Ok(p)
}

fn write(path: PathBuf, text: &str, secret: bool) -> Result<PathBuf, CertError> {
    use std::io::Write;
    let io = |source| CertError::Io { path: path.clone(), source };
    let mut options = std::fs::OpenOptions::new();
    options.write(true).create_new(true);
    #[cfg(unix)]
    if secret {
        use std::os::unix::fs::OpenOptionsExt;
        options.mode(0o600);
    }
    let mut file = options.open(&path).map_err(io)?;
    file.write_all(text.as_bytes()).map_err(io)?;
    Ok(path)
}

/// Writes `ca.pem`, `router.pem` (valid for `hosts`, names or IP addresses) and
/// `NAME.pem` per client, each with its `-key.pem`, into `out`. Refuses to overwrite.
pub fn make(out: &Path, hosts: &[String], clients: &[String], days: u32) -> Result<CertFiles, CertError> {
    let mut seen = std::collections::BTreeSet::new();
    for name in hosts.iter().chain(clients) {
        check(name)?;
    }
    for name in clients.iter().chain(std::iter::once(&"router".to_string())).chain(std::iter::once(&"ca".to_string())) {
        if !seen.insert(name.clone()) {
            return Err(CertError::Twice(name.clone()));
        }
    }
    let mut files =
        vec![out.join("ca.pem"), out.join("ca-key.pem"), out.join("router.pem"), out.join("router-key.pem")];
    for c in clients {
        files.push(out.join(format!("{c}.pem")));
        files.push(out.join(format!("{c}-key.pem")));
    }
    if let Some(f) = files.iter().find(|f| f.exists()) {
        return Err(CertError::Exists(f.clone()));
    }
    std::fs::create_dir_all(out).map_err(|source| CertError::Io { path: out.to_path_buf(), source })?;

    let ca_key = KeyPair::generate()?;
    let mut ca_params = params(Vec::new(), "dmcm certificate authority", days)?;
    ca_params.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    ca_params.key_usages =
        vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign, KeyUsagePurpose::DigitalSignature];
    let ca_cert = ca_params.self_signed(&ca_key)?;
    let ca = write(out.join("ca.pem"), &ca_cert.pem(), false)?;
    let ca_key_path = write(out.join("ca-key.pem"), &ca_key.serialize_pem(), true)?;
    let issuer = Issuer::new(ca_params, ca_key);

    let leaf = |names: Vec<String>, cn: &str, usage: ExtendedKeyUsagePurpose| -> Result<(String, String), CertError> {
        let key = KeyPair::generate()?;
        let mut p = params(names, cn, days)?;
        p.use_authority_key_identifier_extension = true;
        p.key_usages = vec![KeyUsagePurpose::DigitalSignature, KeyUsagePurpose::KeyEncipherment];
        p.extended_key_usages = vec![usage, ExtendedKeyUsagePurpose::ClientAuth];
        let cert = p.signed_by(&key, &issuer)?;
        Ok((cert.pem(), key.serialize_pem()))
    };
    let (cert, key) = leaf(hosts.to_vec(), "dmcm-router", ExtendedKeyUsagePurpose::ServerAuth)?;
    let router = (write(out.join("router.pem"), &cert, false)?, write(out.join("router-key.pem"), &key, true)?);
    let mut made = Vec::new();
    for c in clients {
        let (cert, key) = leaf(vec![c.clone()], c, ExtendedKeyUsagePurpose::ClientAuth)?;
        let cert_path = write(out.join(format!("{c}.pem")), &cert, false)?;
        let key_path = write(out.join(format!("{c}-key.pem")), &key, true)?;
        made.push((c.clone(), cert_path, key_path));
    }
    Ok(CertFiles { ca, ca_key: ca_key_path, router, clients: made })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_call_into_the_same_folder_overwrites_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let hosts = vec!["localhost".to_string(), "127.0.0.1".to_string()];
        let files = make(dir.path(), &hosts, &["collector0".into()], 30).unwrap();
        let before = std::fs::read_to_string(&files.ca).unwrap();
        assert!(before.starts_with("-----BEGIN CERTIFICATE-----"));
        let e = make(dir.path(), &hosts, &["collector0".into()], 30).unwrap_err();
        assert!(matches!(e, CertError::Exists(ref p) if p.ends_with("ca.pem")), "{e}");
        assert_eq!(std::fs::read_to_string(&files.ca).unwrap(), before);
        assert!(matches!(make(dir.path(), &hosts, &["a/b".into()], 30), Err(CertError::BadName(_))));
        assert!(matches!(make(dir.path(), &hosts, &["router".into()], 30), Err(CertError::Twice(_))));
    }
}

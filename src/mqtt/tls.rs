//! TLS for `mqtts://` with rustls on the `ring` provider (rumqttc's default TLS feature
//! builds aws-lc-sys; we hand it a ready `ClientConfig` instead).

use std::path::Path;
use std::sync::Arc;

use rustls::pki_types::pem::PemObject;
use rustls::pki_types::{CertificateDer, PrivateKeyDer};
use rustls::{ClientConfig, RootCertStore};

use super::config::MqttSection;
use super::error::MqttError;

fn certs(key: &'static str, path: &Path) -> Result<Vec<CertificateDer<'static>>, MqttError> {
    let tls = |reason: String| MqttError::Tls {
        key,
        path: path.to_path_buf(),
        reason,
    };
    let certs = CertificateDer::pem_file_iter(path)
        .map_err(|e| tls(e.to_string()))?
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| tls(e.to_string()))?;
    if certs.is_empty() {
        return Err(tls("no PEM certificate in the file".into()));
    }
    Ok(certs)
}

/// The client configuration: roots from `ca_file` or the system store, and the client
/// certificate when `client_cert_file`/`client_key_file` are given.
pub fn client_config(s: &MqttSection) -> Result<Arc<ClientConfig>, MqttError> {
    let mut roots = RootCertStore::empty();
    if let Some(ca) = &s.ca_file {
        for c in certs("mqtt.ca_file", ca)? {
            roots.add(c).map_err(|e| MqttError::Tls {
                key: "mqtt.ca_file",
                path: ca.clone(),
                reason: e.to_string(),
            })?;
        }
    } else {
        let found = rustls_native_certs::load_native_certs();
        roots.add_parsable_certificates(found.certs);
        if roots.is_empty() {
            return Err(MqttError::TlsSetup {
                reason: "no CA certificate in the system store; set mqtt.ca_file".into(),
            });
        }
    }
    // ring, not aws-lc-rs: aws-lc-sys adds a minute of C build on these 2-core machines.
    // rustls 0.23.48 deprecates ring's provider for lacking post-quantum key exchange
    // (X25519MLKEM768); classic ECDHE is what site brokers offer today. Explicit rather than
    // the process default, so another crate enabling aws-lc-rs cannot make it ambiguous.
    #[allow(deprecated)]
    let provider = Arc::new(rustls::crypto::ring::default_provider());
    let builder = ClientConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()
        .map_err(|e| MqttError::TlsSetup {
            reason: e.to_string(),
        })?
        .with_root_certificates(roots);
    let config = match (&s.client_cert_file, &s.client_key_file) {
        (Some(cert), Some(key)) => {
            let chain = certs("mqtt.client_cert_file", cert)?;
            let pk = PrivateKeyDer::from_pem_file(key).map_err(|e| MqttError::Tls {
                key: "mqtt.client_key_file",
                path: key.clone(),
                reason: e.to_string(),
            })?;
            builder
                .with_client_auth_cert(chain, pk)
                .map_err(|e| MqttError::Tls {
                    key: "mqtt.client_key_file",
                    path: key.clone(),
                    reason: e.to_string(),
                })?
        }
        _ => builder.with_no_client_auth(),
    };
    Ok(Arc::new(config))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn files_that_hold_no_certificate_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let ca = dir.path().join("ca.pem");
        std::fs::write(&ca, "not a certificate\n").unwrap();
        let s = MqttSection {
            url: "mqtts://broker".into(),
            ca_file: Some(ca.clone()),
            ..MqttSection::default()
        };
        let e = client_config(&s).unwrap_err().to_string();
        assert!(e.contains("mqtt.ca_file") && e.contains("ca.pem"), "{e}");
        let s = MqttSection {
            ca_file: Some(dir.path().join("missing.pem")),
            ..s
        };
        let e = client_config(&s).unwrap_err().to_string();
        assert!(e.contains("mqtt.ca_file"), "{e}");
    }
}

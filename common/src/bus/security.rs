//! Securing a zenoh network with zenoh's own features: TLS (optionally mutual), user /
//! password authentication, and access-control rules by role, so that collectors can put
//! tasks but only the operator can put a Stop.
//!
//! A [`Roles`] file names who (user names or certificate common names) may publish as
//! which actor kinds; [`Roles::access_control`] turns it into zenoh's `access_control`
//! section, built from the same key layout as [`crate::topics`].

use super::BusError;
use crate::topics::is_valid_name;
use serde::Deserialize;
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

/// The actor kind of the command-line tools' control keys (`dmcm stop`): only a role with
/// `operator = true` may put there.
pub const OPERATOR_KIND: &str = "cli";

/// TLS certificates of one process. `cert`/`key` are its own (a router's server
/// certificate, or a client's certificate under mutual TLS).
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Tls {
    /// The certificate authority that signed the other side's certificate.
    pub ca: PathBuf,
    pub cert: Option<PathBuf>,
    pub key: Option<PathBuf>,
    /// Mutual TLS: a listener asks every client for a certificate signed by `ca`.
    pub mutual: bool,
}

/// This process's user name and password (zenoh's usrpwd authentication).
#[derive(Clone, PartialEq, Eq)]
pub struct Login {
    pub user: String,
    pub password: String,
}

impl std::fmt::Debug for Login {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Login {{ user: {:?}, password: <hidden> }}", self.user)
    }
}

impl Login {
    /// Reads the password from a file (first line), so it never shows in `ps`.
    pub fn from_file(user: &str, password_file: &Path) -> Result<Self, BusError> {
        let text = std::fs::read_to_string(password_file)
            .map_err(|e| BusError::Config(format!("reading the password file {}: {e}", password_file.display())))?;
        let password = text.lines().next().unwrap_or("").trim().to_string();
        if password.is_empty() {
            return Err(BusError::Config(format!("the password file {} is empty", password_file.display())));
        }
        check_name("user name", user)?;
        Ok(Self { user: user.to_string(), password })
    }
}

/// Everything that secures one process's zenoh session. All off by default.
#[derive(Clone, Debug, Default)]
pub struct Security {
    pub tls: Option<Tls>,
    pub login: Option<Login>,
    /// A router's (or listening peer's) `user:password` file: who may connect.
    pub users: Option<PathBuf>,
    pub roles: Option<Roles>,
}

impl Security {
    /// The json5 insertions (path, value) that configure this on a zenoh config;
    /// `listens` says whether the process listens on a `tls/` endpoint.
    pub(crate) fn insertions(&self, listens: bool) -> Result<Vec<(&'static str, String)>, BusError> {
        let mut out = Vec::new();
        let path = |p: &Path| -> Result<String, BusError> {
            if !p.is_file() {
                return Err(BusError::Config(format!("no such file: {}", p.display())));
            }
            Ok(format!("{:?}", p.display().to_string()))
        };
        if let Some(tls) = &self.tls {
            out.push(("transport/link/tls/root_ca_certificate", path(&tls.ca)?));
            match (&tls.cert, &tls.key) {
                (Some(cert), Some(key)) => {
                    if listens {
                        out.push(("transport/link/tls/listen_certificate", path(cert)?));
                        out.push(("transport/link/tls/listen_private_key", path(key)?));
                    }
                    out.push(("transport/link/tls/connect_certificate", path(cert)?));
                    out.push(("transport/link/tls/connect_private_key", path(key)?));
                }
                (None, None) if listens => {
                    return Err(BusError::Config("listening on TLS needs --tls-cert and --tls-key".into()));
                }
                (None, None) if tls.mutual => {
                    return Err(BusError::Config("mutual TLS needs this client's --tls-cert and --tls-key".into()));
                }
                (None, None) => {}
                _ => return Err(BusError::Config("--tls-cert and --tls-key go together".into())),
            }
            // A client that has a certificate presents it; a listener asks for one only under --mtls.
            let mutual = tls.mutual || (!listens && tls.cert.is_some());
            out.push(("transport/link/tls/enable_mtls", mutual.to_string()));
        }
        if let Some(login) = &self.login {
            out.push(("transport/auth/usrpwd/user", format!("{:?}", login.user)));
            out.push(("transport/auth/usrpwd/password", format!("{:?}", login.password)));
        }
        if let Some(users) = &self.users {
            check_users_file(users)?;
            out.push(("transport/auth/usrpwd/dictionary_file", path(users)?));
        }
        if let Some(roles) = &self.roles {
            out.push(("access_control", roles.access_control().to_string()));
        }
        Ok(out)
    }
}

/// Checks a `user:password` file line by line, so a typo fails here and not as a refused client.
fn check_users_file(path: &Path) -> Result<(), BusError> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| BusError::Config(format!("reading the users file {}: {e}", path.display())))?;
    let mut n = 0;
    for (i, line) in text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty()) {
        match line.split_once(':') {
            Some((user, password)) if !user.is_empty() && !password.is_empty() => n += 1,
            _ => return Err(BusError::Config(format!("{} line {}: expected `user:password`", path.display(), i + 1))),
        }
    }
    if n == 0 {
        return Err(BusError::Config(format!("the users file {} names no user", path.display())));
    }
    Ok(())
}

fn check_name(what: &str, name: &str) -> Result<(), BusError> {
    if is_valid_name(name) {
        Ok(())
    } else {
        Err(BusError::Config(format!("invalid {what} `{name}`: use letters, digits, `_`, `-` and `.` only")))
    }
}

/// Who may do what on a secured router (a TOML file of `[[role]]` tables).
#[derive(Clone, Debug, Deserialize, PartialEq, Eq)]
#[serde(deny_unknown_fields)]
pub struct Roles {
    #[serde(rename = "role")]
    pub roles: Vec<Role>,
}

/// One role: the identities in it, and the actor kinds it may publish as. Every role may
/// subscribe to and watch all of `dmcm/**`; nothing else is allowed (default deny).
#[derive(Clone, Debug, Deserialize, PartialEq, Eq)]
#[serde(deny_unknown_fields)]
pub struct Role {
    pub name: String,
    /// Actor kinds (e.g. `collector`), or single instances as `kind/id` (e.g.
    /// `collector/collector0`), whose keys this role may put on, on every plane.
    #[serde(default)]
    pub publish_as: Vec<String>,
    /// May put control messages as the command-line tools (`dmcm stop`).
    #[serde(default)]
    pub operator: bool,
    /// User names (usrpwd authentication) in this role.
    #[serde(default)]
    pub users: Vec<String>,
    /// Client-certificate common names (mutual TLS) in this role.
    #[serde(default)]
    pub cert_common_names: Vec<String>,
}

impl Roles {
    pub fn from_toml(text: &str, origin: &str) -> Result<Self, BusError> {
        let roles: Roles = toml::from_str(text).map_err(|e| BusError::Config(format!("{origin}: {e}")))?;
        roles.check().map_err(|e| BusError::Config(format!("{origin}: {e}")))?;
        Ok(roles)
    }

    pub fn from_file(path: &Path) -> Result<Self, BusError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| BusError::Config(format!("reading the roles file {}: {e}", path.display())))?;
        Self::from_toml(&text, &path.display().to_string())
    }

    fn check(&self) -> Result<(), String> {
        let mut names = BTreeSet::new();
        for role in &self.roles {
            let valid = |what: &str, name: &str, shown: &str| {
                if is_valid_name(name) {
                    Ok(())
                } else {
                    Err(format!("role `{}`: invalid {what} `{shown}`", role.name))
                }
            };
            if !names.insert(role.name.as_str()) {
                return Err(format!("role `{}` is named twice", role.name));
            }
            valid("name", &role.name, &role.name)?;
            for entry in &role.publish_as {
                let (kind, id) = split_publisher(entry);
                valid("actor kind", kind, entry)?;
                if let Some(id) = id {
                    valid("actor id", id, entry)?;
                }
                if kind == OPERATOR_KIND {
                    return Err(format!(
                        "role `{}`: `{OPERATOR_KIND}` is the operator's kind; use `operator = true`",
                        role.name
                    ));
                }
            }
            for user in role.users.iter().chain(&role.cert_common_names) {
                valid("user or common name", user, user)?;
            }
            if role.users.is_empty() && role.cert_common_names.is_empty() {
                return Err(format!("role `{}` names no users and no cert_common_names", role.name));
            }
        }
        Ok(())
    }

    /// zenoh's `access_control` section for these roles: default deny; every role may
    /// subscribe to `dmcm/**` and receive from it; each may put only on the keys of its
    /// actor kinds (and the operator on the command-line tools' keys).
    pub fn access_control(&self) -> serde_json::Value {
        use serde_json::json;
        let mut rules = vec![
            json!({
                "id": "watch",
                "messages": ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query", "query"],
                "flows": ["ingress"],
                "permission": "allow",
                "key_exprs": ["dmcm/**"],
            }),
            json!({
                "id": "receive",
                // query / declare_queryable: recovery asks a publisher's cache (zenoh-ext).
                "messages": ["put", "delete", "reply", "liveliness_token", "declare_subscriber", "declare_liveliness_subscriber", "query", "declare_queryable"],
                "flows": ["egress"],
                "permission": "allow",
                "key_exprs": ["dmcm/**"],
            }),
        ];
        let mut subjects = Vec::new();
        let mut policies = Vec::new();
        for role in &self.roles {
            let mut kinds: Vec<&str> = role.publish_as.iter().map(String::as_str).collect();
            if role.operator {
                kinds.push(OPERATOR_KIND);
            }
            let mut role_rules = vec!["watch".to_string(), "receive".to_string()];
            if !kinds.is_empty() {
                let id = format!("publish-{}", role.name);
                let keys: Vec<String> = kinds
                    .iter()
                    .map(|k| match split_publisher(k) {
                        (kind, Some(id)) => format!("dmcm/*/*/{kind}/{id}/**"),
                        (kind, None) => format!("dmcm/*/*/{kind}/**"),
                    })
                    .collect();
                rules.push(json!({
                    "id": id,
                    // The recovery cache: a queryable under each stream's key, and its replies.
                    "messages": ["put", "delete", "liveliness_token", "declare_queryable", "reply"],
                    "flows": ["ingress"],
                    "permission": "allow",
                    "key_exprs": keys,
                }));
                role_rules.push(id);
            }
            let mut role_subjects = Vec::new();
            if !role.users.is_empty() {
                let id = format!("{}-users", role.name);
                subjects.push(json!({ "id": id, "usernames": role.users }));
                role_subjects.push(id);
            }
            if !role.cert_common_names.is_empty() {
                let id = format!("{}-certs", role.name);
                subjects.push(json!({ "id": id, "cert_common_names": role.cert_common_names }));
                role_subjects.push(id);
            }
            policies.push(json!({ "id": role.name, "rules": role_rules, "subjects": role_subjects }));
        }
        json!({
            "enabled": true,
            "default_permission": "deny",
            "rules": rules,
            "subjects": subjects,
            "policies": policies,
        })
    }
}

/// A `publish_as` entry: an actor kind, or `kind/id` for one instance.
pub fn split_publisher(entry: &str) -> (&str, Option<&str>) {
    match entry.split_once('/') {
        Some((kind, id)) => (kind, Some(id)),
        None => (entry, None),
    }
}

/// Endpoints a listener would open to other machines: anything but loopback.
pub fn exposed_endpoints(listen: &[String]) -> Vec<String> {
    listen
        .iter()
        .filter(|e| {
            let addr = e.split_once('/').map(|(_, a)| a).unwrap_or(e);
            let host = addr.rsplit_once(':').map(|(h, _)| h).unwrap_or(addr);
            let host = host.trim_start_matches('[').trim_end_matches(']');
            !(host == "localhost" || host.starts_with("127.") || host == "::1")
        })
        .cloned()
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    const ROLES: &str = r#"
        [[role]]
        name = "collectors"
        publish_as = ["collector"]
        users = ["collector"]
        cert_common_names = ["collector0", "collector1"]

        [[role]]
        name = "operators"
        operator = true
        users = ["operator"]

        [[role]]
        name = "learner"
        publish_as = ["meta_learner/learner"]
        cert_common_names = ["learner"]

        [[role]]
        name = "watchers"
        users = ["viewer"]
    "#;

    #[test]
    fn roles_become_default_deny_rules_with_each_roles_own_keys() {
        let acl = Roles::from_toml(ROLES, "test").unwrap().access_control();
        assert_eq!(acl["default_permission"], "deny");
        let rule = |id: &str| acl["rules"].as_array().unwrap().iter().find(|r| r["id"] == id).cloned();
        assert_eq!(rule("publish-collectors").unwrap()["key_exprs"], serde_json::json!(["dmcm/*/*/collector/**"]));
        assert_eq!(rule("publish-operators").unwrap()["key_exprs"], serde_json::json!(["dmcm/*/*/cli/**"]));
        assert!(rule("publish-watchers").is_none(), "a watcher publishes nothing");
        assert_eq!(
            rule("publish-learner").unwrap()["key_exprs"],
            serde_json::json!(["dmcm/*/*/meta_learner/learner/**"])
        );
        let policy = |id: &str| acl["policies"].as_array().unwrap().iter().find(|p| p["id"] == id).cloned().unwrap();
        assert_eq!(policy("collectors")["subjects"], serde_json::json!(["collectors-users", "collectors-certs"]));
        assert_eq!(policy("watchers")["rules"], serde_json::json!(["watch", "receive"]));
        // What zenoh itself accepts as its access_control section.
        let mut config = zenoh::Config::default();
        config.insert_json5("access_control", &acl.to_string()).unwrap();
    }

    #[test]
    fn bad_roles_are_refused_by_name() {
        let twice = "[[role]]\nname = \"a\"\nusers = [\"u\"]\n[[role]]\nname = \"a\"\nusers = [\"v\"]\n";
        assert!(Roles::from_toml(twice, "t").unwrap_err().to_string().contains("role `a` is named twice"));
        let nobody = "[[role]]\nname = \"a\"\npublish_as = [\"collector\"]\n";
        assert!(Roles::from_toml(nobody, "t").unwrap_err().to_string().contains("names no users"));
        let cli = "[[role]]\nname = \"a\"\npublish_as = [\"cli\"]\nusers = [\"u\"]\n";
        assert!(Roles::from_toml(cli, "t").unwrap_err().to_string().contains("operator = true"));
        let deep = "[[role]]\nname = \"a\"\npublish_as = [\"collector/c0/x\"]\nusers = [\"u\"]\n";
        assert!(Roles::from_toml(deep, "t").unwrap_err().to_string().contains("invalid actor id `collector/c0/x`"));
        let wild = "[[role]]\nname = \"a\"\npublish_as = [\"*\"]\nusers = [\"u\"]\n";
        assert!(Roles::from_toml(wild, "t").unwrap_err().to_string().contains("invalid actor kind `*`"));
        let typo = "[[role]]\nname = \"a\"\nuser = [\"u\"]\n";
        assert!(Roles::from_toml(typo, "t").unwrap_err().to_string().contains("unknown field `user`"));
    }

    #[test]
    fn only_non_loopback_listeners_are_exposed() {
        let listen: Vec<String> =
            ["tcp/127.0.0.1:7447", "tls/localhost:7448", "tcp/[::1]:7449", "tcp/0.0.0.0:7447", "tls/10.0.0.5:7447"]
                .map(String::from)
                .to_vec();
        assert_eq!(exposed_endpoints(&listen), vec!["tcp/0.0.0.0:7447", "tls/10.0.0.5:7447"]);
    }

    #[test]
    fn a_users_file_with_a_malformed_line_is_refused_with_its_line_number() {
        let dir = tempfile::tempdir().unwrap();
        let users = dir.path().join("users.txt");
        std::fs::write(&users, "collector:secret\noperator\n").unwrap();
        let security = Security { users: Some(users), ..Security::default() };
        let e = security.insertions(true).unwrap_err().to_string();
        assert!(e.contains("line 2: expected `user:password`"), "{e}");
    }
}

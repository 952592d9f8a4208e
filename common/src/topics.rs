//! The one place key expressions are built: `dmcm/{run}/{plane}/{actor}/{id}/{stream}/v{N}`.
//!
//! `actor` is the actor's kind (e.g. `collector`), `id` its instance name in the topology
//! (e.g. `c03`), `stream` what it publishes (e.g. `task`). Consumers subscribe with
//! wildcards, e.g. every task of a run: `dmcm/r1/data/*/*/task/v1`.

use std::fmt;

/// The planes separate traffic by how it must be delivered.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Plane {
    /// Task and sample streams: reliable, blocking, never dropped.
    Data,
    /// Stop, end-of-stream, results: reliable, handled before data.
    Control,
    /// Metrics and logs: reliable, may be sampled by watchers.
    Metrics,
    /// Model and policy weights: latest value wins.
    Model,
    /// Liveliness tokens: who is up.
    Alive,
}

impl Plane {
    pub const ALL: [Plane; 5] = [Plane::Data, Plane::Control, Plane::Metrics, Plane::Model, Plane::Alive];

    pub fn as_str(self) -> &'static str {
        match self {
            Plane::Data => "data",
            Plane::Control => "control",
            Plane::Metrics => "metrics",
            Plane::Model => "model",
            Plane::Alive => "alive",
        }
    }
}

#[derive(Debug, thiserror::Error)]
#[error("invalid {what} `{value}` in a topic: use letters, digits, `_`, `-` and `.` only")]
pub struct TopicError {
    pub what: &'static str,
    pub value: String,
}

/// Whether `value` may stand in a key: letters, digits, `_`, `-` and `.`, not empty. The
/// names that end up in keys (runs, actors, roles, certificate names) all follow it.
pub fn is_valid_name(value: &str) -> bool {
    !value.is_empty() && value.chars().all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.'))
}

fn check(what: &'static str, value: &str) -> Result<(), TopicError> {
    if is_valid_name(value) {
        Ok(())
    } else {
        Err(TopicError { what, value: value.to_string() })
    }
}

/// A concrete key one publisher writes to.
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub struct Topic {
    pub run: String,
    pub plane: Plane,
    pub actor: String,
    pub id: String,
    pub stream: String,
    pub version: u16,
}

impl Topic {
    pub fn new(run: &str, plane: Plane, actor: &str, id: &str, stream: &str, version: u16) -> Result<Self, TopicError> {
        check("run", run)?;
        check("actor kind", actor)?;
        check("actor id", id)?;
        check("stream", stream)?;
        Ok(Self {
            run: run.to_string(),
            plane,
            actor: actor.to_string(),
            id: id.to_string(),
            stream: stream.to_string(),
            version,
        })
    }

    pub fn key(&self) -> String {
        self.to_string()
    }
}

impl fmt::Display for Topic {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "dmcm/{}/{}/{}/{}/{}/v{}",
            self.run,
            self.plane.as_str(),
            self.actor,
            self.id,
            self.stream,
            self.version
        )
    }
}

/// A key expression to subscribe to; `None` fields are wildcards (`*`).
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Pattern {
    pub run: Option<String>,
    pub plane: Option<Plane>,
    pub actor: Option<String>,
    pub id: Option<String>,
    pub stream: Option<String>,
    pub version: Option<u16>,
}

impl Pattern {
    /// Everything of a run.
    pub fn run(run: &str) -> Self {
        Self { run: Some(run.to_string()), ..Self::default() }
    }
    pub fn plane(mut self, plane: Plane) -> Self {
        self.plane = Some(plane);
        self
    }
    pub fn actor(mut self, actor: &str) -> Self {
        self.actor = Some(actor.to_string());
        self
    }
    pub fn id(mut self, id: &str) -> Self {
        self.id = Some(id.to_string());
        self
    }
    pub fn stream(mut self, stream: &str, version: u16) -> Self {
        self.stream = Some(stream.to_string());
        self.version = Some(version);
        self
    }

    pub fn key_expr(&self) -> String {
        let s = |o: &Option<String>| o.clone().unwrap_or_else(|| "*".to_string());
        // A pattern that fixes nothing after some point can end in `**`.
        if self.plane.is_none() && self.actor.is_none() && self.id.is_none() && self.stream.is_none() {
            return format!("dmcm/{}/**", s(&self.run));
        }
        format!(
            "dmcm/{}/{}/{}/{}/{}/{}",
            s(&self.run),
            self.plane.map(|p| p.as_str().to_string()).unwrap_or_else(|| "*".to_string()),
            s(&self.actor),
            s(&self.id),
            s(&self.stream),
            self.version.map(|v| format!("v{v}")).unwrap_or_else(|| "*".to_string())
        )
    }
}

/// The liveliness key of one actor instance.
pub fn alive_key(run: &str, actor: &str, id: &str) -> String {
    format!("dmcm/{run}/alive/{actor}/{id}")
}

/// The liveliness pattern of every actor of a run.
pub fn alive_pattern(run: &str) -> String {
    format!("dmcm/{run}/alive/**")
}

/// Splits a key built by [`Topic`] back into its parts.
pub fn parse(key: &str) -> Option<Topic> {
    let parts: Vec<&str> = key.split('/').collect();
    if parts.len() != 7 || parts[0] != "dmcm" {
        return None;
    }
    let plane = Plane::ALL.into_iter().find(|p| p.as_str() == parts[2])?;
    let version = parts[6].strip_prefix('v')?.parse().ok()?;
    Topic::new(parts[1], plane, parts[3], parts[4], parts[5], version).ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_follow_the_scheme_and_parse_back() {
        let t = Topic::new("r1", Plane::Data, "collector", "c03", "task", 1).unwrap();
        assert_eq!(t.key(), "dmcm/r1/data/collector/c03/task/v1");
        assert_eq!(parse(&t.key()), Some(t));
    }

    #[test]
    fn patterns_use_wildcards() {
        let p = Pattern::run("r1").plane(Plane::Data).stream("task", 1);
        assert_eq!(p.key_expr(), "dmcm/r1/data/*/*/task/v1");
        assert_eq!(Pattern::run("r1").key_expr(), "dmcm/r1/**");
    }

    #[test]
    fn bad_segments_are_refused() {
        let e = Topic::new("r1", Plane::Data, "col/x", "c", "task", 1).unwrap_err();
        assert!(e.to_string().contains("col/x"));
        assert!(Topic::new("r*", Plane::Data, "a", "b", "c", 1).is_err());
    }
}

//! The edge crate's errors. An input error says *where* it is — a request parameter, a scenario
//! key, an override, a plan key — apart from *what* is wrong, so each front end names the place
//! in its own words: `--backend` on the command line, `backend=` in Python, `axes."camera.psi.initial"`
//! in a plan. A message may name another parameter as `⟦name⟧` or `⟦name=value⟧` (a hint such
//! as "use ⟦measurement=ideal⟧"); [`InputError::render`] spells those too. Exit codes are the
//! binary's business, not this module's.

use std::fmt;

/// A parameter of a request: a flag on the command line, a keyword argument in Python.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Param {
    /// The GPU backend.
    Backend,
    /// How y is measured.
    Measurement,
    /// The tracker's path (cpu, gpu, auto).
    Tracker,
    /// The noise seed.
    Seed,
    /// Simulated time, s.
    Duration,
    /// The output folder or file.
    Out,
    /// Overwrite a non-empty output folder.
    Force,
    /// Write every frame.
    DumpFrames,
    /// Write the animation.
    Animation,
    /// The tracking window's side.
    Window,
    /// The tracker's starting point.
    Init,
    /// Joint angles.
    Theta,
    /// The camera angle.
    Psi,
    /// Image noise σ.
    Noise,
    /// Runs per batch of a rendered sweep.
    Batch,
    /// Worker threads.
    Jobs,
    /// Images given in memory.
    Images,
    /// Whole frames with each observation.
    Frames,
    /// The tracking window's pixels with each observation.
    Windows,
    /// Continue a sweep's folder.
    Resume,
    /// One shard of a sweep.
    Shard,
}

impl Param {
    /// Every parameter, for [`Param::from_name`].
    const ALL: [Param; 21] = [
        Param::Backend,
        Param::Measurement,
        Param::Tracker,
        Param::Seed,
        Param::Duration,
        Param::Out,
        Param::Force,
        Param::DumpFrames,
        Param::Animation,
        Param::Window,
        Param::Init,
        Param::Theta,
        Param::Psi,
        Param::Noise,
        Param::Batch,
        Param::Jobs,
        Param::Images,
        Param::Frames,
        Param::Windows,
        Param::Resume,
        Param::Shard,
    ];

    /// The parameter's name in snake case (Python's keyword).
    pub fn name(self) -> &'static str {
        match self {
            Param::Backend => "backend",
            Param::Measurement => "measurement",
            Param::Tracker => "tracker",
            Param::Seed => "seed",
            Param::Duration => "duration",
            Param::Out => "out",
            Param::Force => "force",
            Param::DumpFrames => "dump_frames",
            Param::Animation => "animation",
            Param::Window => "window",
            Param::Init => "init",
            Param::Theta => "theta",
            Param::Psi => "psi",
            Param::Noise => "noise",
            Param::Batch => "batch",
            Param::Jobs => "jobs",
            Param::Images => "images",
            Param::Frames => "frames",
            Param::Windows => "windows",
            Param::Resume => "resume",
            Param::Shard => "shard",
        }
    }

    /// The parameter named `name` (snake case).
    pub fn from_name(name: &str) -> Option<Param> {
        Param::ALL.into_iter().find(|p| p.name() == name)
    }

    /// Whether the parameter is an on/off switch (`--force`, `force=True`).
    pub fn is_switch(self) -> bool {
        matches!(
            self,
            Param::Force | Param::DumpFrames | Param::Animation | Param::Frames | Param::Windows | Param::Resume
        )
    }
}

/// Where an input error is.
#[derive(Debug, Clone, PartialEq)]
pub enum At {
    /// A request parameter, with the value given (as text) when it matters.
    Param {
        /// Which.
        param: Param,
        /// What was given.
        value: Option<String>,
    },
    /// A scenario key: where the scenario came from (a file, `scenario paper`) and the key's
    /// dotted path (`controller.c`, `faults[0].t1`).
    Key {
        /// The file or built-in.
        origin: String,
        /// The key's path.
        key: String,
    },
    /// A `KEY=VALUE` override as given.
    Override(String),
    /// A key of a sweep plan: the plan's origin and the key as the plan writes it
    /// (`axes."camera.psi.initial"`, `seeds`).
    PlanKey {
        /// The plan file (or `plan`).
        origin: String,
        /// The key.
        key: String,
    },
    /// A file or folder the user named (its path as given).
    File(String),
}

/// A problem with what the user gave: where, and what is wrong.
#[derive(Debug, Clone, PartialEq)]
pub struct InputError {
    /// Where (None: the message says it all).
    pub at: Option<At>,
    /// What is wrong; may name parameters as `⟦name⟧` or `⟦name=value⟧`.
    pub what: String,
}

/// How a front end names parameters and overrides.
pub trait Words {
    /// A parameter, with a value when one is given (`--measurement ideal`, `measurement='ideal'`).
    fn param(&self, p: Param, value: Option<&str>) -> String;
    /// An override as given (`--set K=V`).
    fn overrides(&self, o: &str) -> String;
}

/// The library's own words (what [`fmt::Display`] writes): `measurement rendered`, `set K=V`.
pub struct Neutral;

impl Words for Neutral {
    fn param(&self, p: Param, value: Option<&str>) -> String {
        match value {
            Some(v) => format!("{} {v}", p.name()),
            None => p.name().to_string(),
        }
    }
    fn overrides(&self, o: &str) -> String {
        format!("set {o}")
    }
}

/// The command line's words: `--dump-frames`, `--measurement ideal`, `--set K=V`.
pub struct Flags;

impl Words for Flags {
    fn param(&self, p: Param, value: Option<&str>) -> String {
        let flag = format!("--{}", p.name().replace('_', "-"));
        match value {
            Some(v) => format!("{flag} {v}"),
            None => flag,
        }
    }
    fn overrides(&self, o: &str) -> String {
        format!("--set {o}")
    }
}

/// Python's words: `measurement='ideal'`, `force=True`, `override 'K=V'`.
pub struct Keywords;

impl Words for Keywords {
    fn param(&self, p: Param, value: Option<&str>) -> String {
        match value {
            Some(v) if v.parse::<f64>().is_ok() => format!("{}={v}", p.name()),
            Some(v) => format!("{}={v:?}", p.name()),
            None if p.is_switch() => format!("{}=True", p.name()),
            None => p.name().to_string(),
        }
    }
    fn overrides(&self, o: &str) -> String {
        format!("override {o:?}")
    }
}

/// A sweep plan's words: its own keys, `measurement = "ideal"`.
pub struct PlanKeys;

impl Words for PlanKeys {
    fn param(&self, p: Param, value: Option<&str>) -> String {
        match value {
            Some(v) => format!("{} = {v:?}", p.name()),
            None => p.name().to_string(),
        }
    }
    fn overrides(&self, o: &str) -> String {
        o.to_string()
    }
}

impl InputError {
    /// The message in a front end's words: `WHERE: WHAT`.
    pub fn render(&self, words: &dyn Words) -> String {
        let what = spell(&self.what, words);
        match &self.at {
            None => what,
            Some(At::Param { param, value }) => format!("{}: {what}", words.param(*param, value.as_deref())),
            Some(At::Key { origin, key }) => format!("{origin}: key `{key}`: {what}"),
            Some(At::Override(o)) => format!("{}: {what}", words.overrides(o)),
            Some(At::PlanKey { origin, key }) => format!("{origin}: {key}: {what}"),
            Some(At::File(f)) => format!("{f}: {what}"),
        }
    }
}

/// `⟦name⟧` and `⟦name=value⟧` spelled in `words`; anything else between the brackets is left.
pub fn spell(text: &str, words: &dyn Words) -> String {
    let mut out = String::with_capacity(text.len());
    let mut rest = text;
    while let Some(i) = rest.find('⟦') {
        out.push_str(&rest[..i]);
        let after = &rest[i + '⟦'.len_utf8()..];
        let Some(j) = after.find('⟧') else {
            out.push_str(&rest[i..]);
            return out;
        };
        let inner = &after[..j];
        let (name, value) = match inner.split_once('=') {
            Some((n, v)) => (n, Some(v)),
            None => (inner, None),
        };
        match Param::from_name(name) {
            Some(p) => out.push_str(&words.param(p, value)),
            None => out.push_str(inner),
        }
        rest = &after[j + '⟧'.len_utf8()..];
    }
    out.push_str(rest);
    out
}

/// The errors of smc-servo.
#[derive(Debug, Clone, PartialEq)]
pub enum Error {
    /// A problem with what the user gave (scenario, parameter, file).
    Input(Box<InputError>),
    /// A failure while running (no GPU adapter, a write that failed, a finite escape).
    Runtime(String),
}

impl Error {
    /// An input error whose message says it all.
    pub fn input(what: impl Into<String>) -> Self {
        Error::Input(Box::new(InputError { at: None, what: what.into() }))
    }

    /// An input error at `at`.
    pub fn at(at: At, what: impl Into<String>) -> Self {
        Error::Input(Box::new(InputError { at: Some(at), what: what.into() }))
    }

    /// An input error in a request parameter, with the value given.
    pub fn param(param: Param, value: Option<String>, what: impl Into<String>) -> Self {
        Error::at(At::Param { param, value }, what)
    }

    /// An input error in a scenario key.
    pub fn key(origin: impl Into<String>, key: impl Into<String>, what: impl Into<String>) -> Self {
        Error::at(At::Key { origin: origin.into(), key: key.into() }, what)
    }

    /// An input error in a file or folder the user named.
    pub fn file(path: impl fmt::Display, what: impl Into<String>) -> Self {
        Error::at(At::File(path.to_string()), what)
    }

    /// A runtime error.
    pub fn runtime(what: impl Into<String>) -> Self {
        Error::Runtime(what.into())
    }

    /// Whether the user's input is at fault.
    pub fn is_input(&self) -> bool {
        matches!(self, Error::Input(_))
    }

    /// The input error, if this is one.
    pub fn as_input(&self) -> Option<&InputError> {
        match self {
            Error::Input(e) => Some(e),
            Error::Runtime(_) => None,
        }
    }

    /// The message in a front end's words.
    pub fn render(&self, words: &dyn Words) -> String {
        match self {
            Error::Input(e) => e.render(words),
            Error::Runtime(m) => m.clone(),
        }
    }

    /// The same error with its message prefixed (`context: message`), its place kept.
    pub fn context(self, context: impl fmt::Display) -> Self {
        match self {
            Error::Input(mut e) => {
                e.what = format!("{context}: {}", e.what);
                Error::Input(e)
            }
            Error::Runtime(m) => Error::Runtime(format!("{context}: {m}")),
        }
    }
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.render(&Neutral))
    }
}

impl std::error::Error for Error {}

impl From<smc_control::Error> for Error {
    fn from(e: smc_control::Error) -> Self {
        match e {
            smc_control::Error::Input(m) => Error::input(m),
            smc_control::Error::Runtime(m) => Error::Runtime(m),
        }
    }
}

impl From<Error> for smc_control::Error {
    /// For the core's traits (`Sensor`, `Observer`): the message in the library's words.
    fn from(e: Error) -> Self {
        match e {
            Error::Input(_) => smc_control::Error::Input(e.to_string()),
            Error::Runtime(m) => smc_control::Error::Runtime(m),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_front_end_names_the_parameter_its_way() {
        let e = Error::param(
            Param::Measurement,
            Some("rendered".into()),
            "the siso plant has no camera; use ⟦measurement=ideal⟧",
        );
        assert_eq!(e.render(&Flags), "--measurement rendered: the siso plant has no camera; use --measurement ideal");
        assert_eq!(
            e.render(&Keywords),
            "measurement=\"rendered\": the siso plant has no camera; use measurement=\"ideal\""
        );
        assert_eq!(e.to_string(), "measurement rendered: the siso plant has no camera; use measurement ideal");
        let f = Error::file("out", "folder is not empty (use ⟦force⟧ to overwrite)");
        assert_eq!(f.render(&Flags), "out: folder is not empty (use --force to overwrite)");
        assert_eq!(f.render(&Keywords), "out: folder is not empty (use force=True to overwrite)");
        assert_eq!(Error::param(Param::DumpFrames, None, "x").render(&Flags), "--dump-frames: x");
        assert_eq!(Error::param(Param::Duration, Some("-1".into()), "x").render(&Keywords), "duration=-1: x");
    }

    #[test]
    fn unknown_or_unclosed_markers_are_left_as_text() {
        assert_eq!(spell("a ⟦nope⟧ b", &Flags), "a nope b");
        assert_eq!(spell("a ⟦force", &Flags), "a ⟦force");
        assert_eq!(spell("use ⟦measurement=ideal⟧", &PlanKeys), "use measurement = \"ideal\"");
    }
}

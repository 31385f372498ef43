//! Sections with a `kind` (`plant`, `reference`, `controller`) and the pre-compensator set:
//! `kind` picks the variant, the other keys are that variant's. The kind names are listed once
//! here ([`PLANT_KINDS`], [`REFERENCE_KINDS`], [`CONTROLLER_KINDS`]).

use super::*;

/// `plant.kind` values, the default first.
pub const PLANT_KINDS: &[&str] = &["visual-servo", "nonlinear-mimo", "siso-unknown-sign"];
/// `reference.kind` values, the default first.
pub const REFERENCE_KINDS: &[&str] = &["circle", "sine", "hold"];
/// `controller.kind` values, the default first.
pub const CONTROLLER_KINDS: &[&str] = &["smc", "fixed-s", "smc-refined", "calibrated", "adaptive", "broyden", "kalman"];

/// Deserialize one section's table (without its `kind`) into `T`. The message of an error
/// starts with the key inside the section in backticks, which [`from_table`] joins to the
/// section's path.
fn section<T: DeserializeOwned>(t: toml::Table) -> Result<T, String> {
    serde_path_to_error::deserialize(toml::Value::Table(t)).map_err(|e| {
        let path = e.path().to_string();
        let inner = first_line(&e.into_inner().to_string());
        if path == "." || path.is_empty() { inner } else { format!("`{path}`: {inner}") }
    })
}

/// Remove and return `kind` (None when absent); an error unless it is one of `kinds`.
fn take_kind(t: &mut toml::Table, kinds: &[&str]) -> Result<Option<String>, String> {
    match t.remove("kind") {
        None => Ok(None),
        Some(toml::Value::String(k)) if kinds.contains(&k.as_str()) => Ok(Some(k)),
        Some(toml::Value::String(k)) => Err(format!("`kind`: unknown '{k}' ({})", kinds.join(", "))),
        Some(v) => Err(format!("`kind`: expected a string, got {}", v.type_str())),
    }
}

impl TryFrom<toml::Table> for PlantSpec {
    type Error = String;
    fn try_from(mut t: toml::Table) -> Result<Self, String> {
        let kind = take_kind(&mut t, PLANT_KINDS)?;
        Ok(match kind.as_deref().unwrap_or(PLANT_KINDS[0]) {
            "nonlinear-mimo" => PlantSpec::NonlinearMimo(section(t)?),
            "siso-unknown-sign" => PlantSpec::SisoUnknownSign(section(t)?),
            _ => PlantSpec::VisualServo(section(t)?),
        })
    }
}

impl TryFrom<toml::Table> for ReferenceSpec {
    type Error = String;
    fn try_from(mut t: toml::Table) -> Result<Self, String> {
        let kind = take_kind(&mut t, REFERENCE_KINDS)?;
        Ok(match kind.as_deref().unwrap_or(REFERENCE_KINDS[0]) {
            "sine" => ReferenceSpec::Sine(section(t)?),
            "hold" => ReferenceSpec::Hold(section(t)?),
            _ => ReferenceSpec::Circle(section(t)?),
        })
    }
}

impl TryFrom<toml::Table> for ControllerSpec {
    type Error = String;
    fn try_from(mut t: toml::Table) -> Result<Self, String> {
        let kind = take_kind(&mut t, CONTROLLER_KINDS)?;
        Ok(match kind.as_deref().unwrap_or(CONTROLLER_KINDS[0]) {
            "fixed-s" => ControllerSpec::FixedS(section(t)?),
            "smc-refined" => ControllerSpec::SmcRefined(section(t)?),
            "calibrated" => ControllerSpec::Calibrated(section(t)?),
            "adaptive" => ControllerSpec::Adaptive(section(t)?),
            "broyden" => ControllerSpec::Broyden(section(t)?),
            "kalman" => ControllerSpec::Kalman(section(t)?),
            _ => ControllerSpec::Smc(section(t)?),
        })
    }
}

impl TryFrom<toml::Value> for PreCompSpec {
    type Error = String;
    fn try_from(v: toml::Value) -> Result<Self, String> {
        match v {
            toml::Value::String(s) => match s.as_str() {
                "image-plane" => Ok(PreCompSpec::Named(PreCompSet::ImagePlane)),
                "sign" => Ok(PreCompSpec::Named(PreCompSet::Sign)),
                "image-plane-with-reflections" => Ok(PreCompSpec::Named(PreCompSet::ImagePlaneWithReflections)),
                _ => Err(format!(
                    "unknown set '{s}' (image-plane, image-plane-with-reflections, sign, or a list of matrices)"
                )),
            },
            toml::Value::Array(_) => v
                .try_into::<Vec<Vec<Vec<f64>>>>()
                .map(PreCompSpec::Explicit)
                .map_err(|e| format!("a list of matrices (lists of rows of numbers): {}", first_line(&e.to_string()))),
            other => Err(format!("expected a set name or a list of matrices, got {}", other.type_str())),
        }
    }
}

impl ReferenceSpec {
    /// γ of A_m = −diag(γ); its length is the output dimension l.
    pub fn gamma(&self) -> &[f64] {
        match self {
            ReferenceSpec::Circle(c) => &c.gamma,
            ReferenceSpec::Sine(s) => &s.gamma,
            ReferenceSpec::Hold(h) => &h.gamma,
        }
    }
}

impl PlantSpec {
    /// The kind, as written in the file.
    pub fn kind(&self) -> &'static str {
        match self {
            PlantSpec::VisualServo(_) => "visual-servo",
            PlantSpec::NonlinearMimo(_) => "nonlinear-mimo",
            PlantSpec::SisoUnknownSign(_) => "siso-unknown-sign",
        }
    }

    /// The plant's output dimension l.
    pub fn dim(&self) -> usize {
        match self {
            PlantSpec::VisualServo(_) | PlantSpec::NonlinearMimo(_) => 2,
            PlantSpec::SisoUnknownSign(_) => 1,
        }
    }
}

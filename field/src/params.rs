//! Range checks shared by the configurable filter sections; messages name
//! `section.name` as the config file spells them.

/// Particle counts a filter accepts.
pub const MAX_PARTICLES: usize = 100_000;

pub fn check_particles(section: &str, n: usize) -> Result<(), String> {
    if n == 0 || n > MAX_PARTICLES {
        return Err(format!(
            "{section}.particles must be in 1..={MAX_PARTICLES}"
        ));
    }
    Ok(())
}

/// Every value finite and ≥ 0.
pub fn check_non_negative(section: &str, values: &[(&str, f64)]) -> Result<(), String> {
    for &(name, v) in values {
        if !v.is_finite() || v < 0.0 {
            return Err(format!("{section}.{name}: {v} must be >= 0"));
        }
    }
    Ok(())
}

/// Every value finite and > 0.
pub fn check_positive(section: &str, values: &[(&str, f64)]) -> Result<(), String> {
    for &(name, v) in values {
        if !v.is_finite() || v <= 0.0 {
            return Err(format!("{section}.{name}: {v} must be > 0"));
        }
    }
    Ok(())
}

/// Every value in [0, 1].
pub fn check_unit_interval(section: &str, values: &[(&str, f64)]) -> Result<(), String> {
    for &(name, v) in values {
        if !(0.0..=1.0).contains(&v) {
            return Err(format!("{section}.{name}: {v} must be in [0, 1]"));
        }
    }
    Ok(())
}

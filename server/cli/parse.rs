//! Value parsers for the command line: each names the value that is wrong. Currents and grid
//! sizes are parsed by the library's own parsers (`FromStr for Currents`,
//! `planning::parse_cells`), the ones the API uses.

use nalgebra::Vector2;

/// Two finite numbers separated by a comma; `axes` name them in errors.
fn pair(text: &str, axes: [&str; 2]) -> Result<[f64; 2], String> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    let mut out = [0.0; 2];
    for ((slot, part), axis) in out.iter_mut().zip(&parts).zip(axes) {
        let v: f64 = part
            .parse()
            .map_err(|_| format!("{axis} is `{part}`, not a number"))?;
        if !v.is_finite() {
            return Err(format!("{axis} is {v}, not a finite number"));
        }
        *slot = v;
    }
    Ok(out)
}

/// A force `FX,FY` [N].
pub fn force(text: &str) -> Result<Vector2<f64>, String> {
    let n = text.split(',').count();
    if n != 2 {
        return Err(format!("expected FX,FY in newtons, got {n} values"));
    }
    pair(text, ["FX", "FY"]).map(Vector2::from)
}

/// A rig-frame point `X,Y` [um].
pub fn point_um(text: &str) -> Result<[f64; 2], String> {
    if text.split(',').count() != 2 {
        return Err(format!("expected X,Y in um, got `{text}`"));
    }
    pair(text, ["X", "Y"])
}

/// An image point `X,Y` [px].
pub fn point_px(text: &str) -> Result<[f64; 2], String> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    if parts.len() != 2 {
        return Err(format!("expected X,Y in pixels, got `{text}`"));
    }
    let mut out = [0.0; 2];
    for (slot, part) in out.iter_mut().zip(&parts) {
        let v: f64 = part
            .parse()
            .map_err(|_| format!("`{part}` is not a number"))?;
        if !v.is_finite() {
            return Err(format!("{v} is not a finite number"));
        }
        *slot = v;
    }
    Ok(out)
}

//! The thesis's fitted field model: a 5th-order polynomial surface per field component per coil
//! (`Poly55` of the thesis appendix "Matlab surface fits for B", 21 coefficients each), and the
//! least-squares fit that makes one from field samples (an FEM export or Hall-probe readings).
//!
//! Units inside a coefficient file: B per ampere in mT/A, x and y in mm (rig frame). Monomials in
//! Matlab's order: p00 p10 p01 p20 p11 p02 p30 p21 p12 p03 p40 p31 p22 p13 p04 p50 p41 p32 p23 p14
//! p05, where p_ij multiplies x^i y^j. The gradient is the polynomial's exact derivative; the
//! fitted dB_x/dy and dB_y/dx are averaged, since the true field is curl-free.
//!
//! The thesis's own coefficient list is incomplete (PHYSICS.md), so no coefficients ship with the
//! code: fit them to your samples with `microsteer fit-field`.

use nalgebra::{DMatrix, DVector, Matrix2, Vector2};
use serde::{Deserialize, Serialize};

use super::coils::CoilId;
use super::field_model::{CoilFields, FieldModel, UnitField};

/// Coefficients per polynomial.
pub const TERMS: usize = 21;

/// Exponents (i, j) of x^i y^j in Matlab's `poly55` order.
pub const EXPONENTS: [(u8, u8); TERMS] = {
    let mut out = [(0u8, 0u8); TERMS];
    let mut k = 0;
    let mut degree = 0u8;
    while degree <= 5 {
        let mut j = 0u8;
        while j <= degree {
            out[k] = (degree - j, j);
            k += 1;
            j += 1;
        }
        degree += 1;
    }
    out
};

/// Format tag written into every coefficient file.
pub const FORMAT: &str = "microsteer-poly55-v1";

/// One coil's two polynomials, as stored in a coefficient file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Poly55Coil {
    /// `"+x"`, `"-x"`, `"+y"` or `"-y"`.
    pub name: String,
    /// B_x per ampere [mT/A], 21 coefficients for x, y in mm.
    pub bx: Vec<f64>,
    /// B_y per ampere [mT/A].
    pub by: Vec<f64>,
    /// RMS residual of the fit for B_x and B_y [mT/A] (informational).
    #[serde(default)]
    pub rms_residual_mt_per_a: [f64; 2],
}

/// A coefficient file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Poly55File {
    pub format: String,
    pub units: String,
    /// Where the samples were: [x_min, x_max, y_min, y_max] [mm]. Outside, the polynomial
    /// extrapolates and should not be trusted.
    pub region_mm: [f64; 4],
    /// Where the coefficients came from.
    pub source: String,
    /// Four coils in the order +x, -x, +y, -y.
    pub coil: Vec<Poly55Coil>,
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum Poly55Error {
    #[error("poly55 file: {0}")]
    File(String),
    #[error("field samples, line {line}: {message}")]
    Sample { line: usize, message: String },
    #[error("field samples: {0}")]
    Fit(String),
}

/// The fitted model, ready to evaluate.
#[derive(Clone, Debug)]
pub struct Poly55Field {
    /// [coil][component x/y][term], mT/A with x, y in mm.
    coefficients: [[[f64; TERMS]; 2]; 4],
    region_mm: [f64; 4],
    source: String,
}

impl Poly55Field {
    pub fn from_file(file: &Poly55File) -> Result<Self, Poly55Error> {
        if file.format != FORMAT {
            return Err(Poly55Error::File(format!(
                "format is {:?}, expected {FORMAT:?}",
                file.format
            )));
        }
        if file.coil.len() != 4 {
            return Err(Poly55Error::File(format!(
                "needs 4 [[coil]] tables (+x, -x, +y, -y), found {}",
                file.coil.len()
            )));
        }
        let mut coefficients = [[[0.0; TERMS]; 2]; 4];
        for (slot, coil) in CoilId::ALL.iter().zip(&file.coil) {
            if coil.name != slot.name() {
                return Err(Poly55Error::File(format!(
                    "coil tables must be in the order +x, -x, +y, -y: found {:?} where {:?} belongs",
                    coil.name,
                    slot.name()
                )));
            }
            for (component, values) in [(0, &coil.bx), (1, &coil.by)] {
                let key = if component == 0 { "bx" } else { "by" };
                if values.len() != TERMS {
                    return Err(Poly55Error::File(format!(
                        "coil {} {key}: needs {TERMS} coefficients, found {}",
                        coil.name,
                        values.len()
                    )));
                }
                if let Some(bad) = values.iter().find(|v| !v.is_finite()) {
                    return Err(Poly55Error::File(format!(
                        "coil {} {key}: coefficient {bad} is not a finite number",
                        coil.name
                    )));
                }
                coefficients[slot.index()][component].copy_from_slice(values);
            }
        }
        Ok(Poly55Field {
            coefficients,
            region_mm: file.region_mm,
            source: file.source.clone(),
        })
    }

    pub fn parse_toml(text: &str) -> Result<Self, Poly55Error> {
        let file: Poly55File =
            toml::from_str(text).map_err(|e| Poly55Error::File(e.to_string()))?;
        Poly55Field::from_file(&file)
    }

    pub fn region_mm(&self) -> [f64; 4] {
        self.region_mm
    }
}

/// Value, d/dx and d/dy of one polynomial at (x, y) [mm].
fn evaluate(c: &[f64; TERMS], x: f64, y: f64) -> (f64, f64, f64) {
    let mut px = [1.0; 6];
    let mut py = [1.0; 6];
    for k in 1..6 {
        px[k] = px[k - 1] * x;
        py[k] = py[k - 1] * y;
    }
    let (mut v, mut dx, mut dy) = (0.0, 0.0, 0.0);
    for (coef, &(i, j)) in c.iter().zip(EXPONENTS.iter()) {
        let (i, j) = (i as usize, j as usize);
        v += coef * px[i] * py[j];
        if i > 0 {
            dx += coef * i as f64 * px[i - 1] * py[j];
        }
        if j > 0 {
            dy += coef * j as f64 * px[i] * py[j - 1];
        }
    }
    (v, dx, dy)
}

impl FieldModel for Poly55Field {
    fn coil_fields(&self, p_m: Vector2<f64>) -> CoilFields {
        let (x, y) = (p_m.x * 1e3, p_m.y * 1e3);
        std::array::from_fn(|c| {
            let (bx, bx_x, bx_y) = evaluate(&self.coefficients[c][0], x, y);
            let (by, by_x, by_y) = evaluate(&self.coefficients[c][1], x, y);
            let off = 0.5 * (bx_y + by_x);
            // mT/A -> T/A; mT/(A mm) -> T/(A m) is a factor 1.
            UnitField {
                b: Vector2::new(bx, by) * 1e-3,
                grad: Matrix2::new(bx_x, off, off, by_y),
            }
        })
    }

    fn describe(&self) -> String {
        format!("fitted Poly55 surfaces ({})", self.source)
    }
}

/// One field sample: B per ampere of one coil at one point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FieldSampleRow {
    pub x_um: f64,
    pub y_um: f64,
    pub coil: CoilId,
    /// Per ampere [mT/A].
    pub bx_mt: f64,
    pub by_mt: f64,
}

/// Parse sample CSV: a header naming `x_um, y_um, coil, bx_mt, by_mt` in any order, and
/// optionally `current_a` (the current the sample was taken at; without it, samples are per 1 A).
/// `coil` is `+x`, `-x`, `+y`, `-y` or 0..3.
pub fn parse_samples_csv(text: &str) -> Result<Vec<FieldSampleRow>, Poly55Error> {
    let mut lines = text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim()))
        .filter(|(_, l)| !l.is_empty() && !l.starts_with('#'));
    let (header_line, header) = lines.next().ok_or(Poly55Error::Sample {
        line: 1,
        message: "empty file: expected a header x_um,y_um,coil,bx_mt,by_mt".into(),
    })?;
    let names: Vec<&str> = header.split(',').map(str::trim).collect();
    let column = |name: &str| names.iter().position(|n| *n == name);
    let required = ["x_um", "y_um", "coil", "bx_mt", "by_mt"];
    let mut idx = [0usize; 5];
    for (slot, name) in idx.iter_mut().zip(required) {
        *slot = column(name).ok_or_else(|| Poly55Error::Sample {
            line: header_line,
            message: format!("header has no column `{name}` (found: {header})"),
        })?;
    }
    let current_col = column("current_a");
    let mut rows = Vec::new();
    for (line, text) in lines {
        let cells: Vec<&str> = text.split(',').map(str::trim).collect();
        if cells.len() != names.len() {
            return Err(Poly55Error::Sample {
                line,
                message: format!("{} cells, the header has {}", cells.len(), names.len()),
            });
        }
        let number = |col: usize| -> Result<f64, Poly55Error> {
            let v: f64 = cells[col].parse().map_err(|_| Poly55Error::Sample {
                line,
                message: format!("`{}` is `{}`, not a number", names[col], cells[col]),
            })?;
            if v.is_finite() {
                Ok(v)
            } else {
                Err(Poly55Error::Sample {
                    line,
                    message: format!("`{}` is {v}, not a finite number", names[col]),
                })
            }
        };
        let coil = CoilId::parse(cells[idx[2]]).ok_or_else(|| Poly55Error::Sample {
            line,
            message: format!(
                "coil `{}` is not one of +x, -x, +y, -y, 0..3",
                cells[idx[2]]
            ),
        })?;
        let per_amp = match current_col {
            Some(col) => {
                let i = number(col)?;
                if i == 0.0 {
                    return Err(Poly55Error::Sample {
                        line,
                        message: "current_a is 0: the field per ampere is undefined".into(),
                    });
                }
                1.0 / i
            }
            None => 1.0,
        };
        rows.push(FieldSampleRow {
            x_um: number(idx[0])?,
            y_um: number(idx[1])?,
            coil,
            bx_mt: number(idx[3])? * per_amp,
            by_mt: number(idx[4])? * per_amp,
        });
    }
    Ok(rows)
}

/// Least-squares Poly55 fit of every coil's B_x and B_y to the samples.
///
/// Coordinates are scaled by the largest |x|, |y| before the SVD solve so the 21 columns are of
/// comparable size (x^5 in mm spans five orders of magnitude otherwise).
pub fn fit(samples: &[FieldSampleRow], source: &str) -> Result<Poly55File, Poly55Error> {
    if samples.is_empty() {
        return Err(Poly55Error::Fit("no samples".into()));
    }
    let mut region = [
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    ];
    for s in samples {
        let (x, y) = (s.x_um * 1e-3, s.y_um * 1e-3);
        region = [
            region[0].min(x),
            region[1].max(x),
            region[2].min(y),
            region[3].max(y),
        ];
    }
    let scale = region.iter().fold(0.0f64, |m, v| m.max(v.abs())).max(1e-9);
    let mut coils = Vec::with_capacity(4);
    for coil in CoilId::ALL {
        let rows: Vec<&FieldSampleRow> = samples.iter().filter(|s| s.coil == coil).collect();
        if rows.len() < TERMS {
            return Err(Poly55Error::Fit(format!(
                "coil {coil}: {} samples, a 5th-order surface needs at least {TERMS}",
                rows.len()
            )));
        }
        let design = DMatrix::from_fn(rows.len(), TERMS, |r, k| {
            let (i, j) = EXPONENTS[k];
            let (u, v) = (rows[r].x_um * 1e-3 / scale, rows[r].y_um * 1e-3 / scale);
            u.powi(i as i32) * v.powi(j as i32)
        });
        let svd = design.clone().svd(true, true);
        let largest = svd.singular_values.max();
        let smallest = svd.singular_values.min();
        if smallest <= largest * 1e-10 {
            return Err(Poly55Error::Fit(format!(
                "coil {coil}: the sample points do not determine a 5th-order surface \
                 (they lie on too few lines or too small an area)"
            )));
        }
        let mut fitted = [Vec::new(), Vec::new()];
        let mut rms = [0.0; 2];
        for component in 0..2 {
            let target = DVector::from_iterator(
                rows.len(),
                rows.iter()
                    .map(|s| if component == 0 { s.bx_mt } else { s.by_mt }),
            );
            let solution = svd
                .solve(&target, largest * 1e-14)
                .map_err(|e| Poly55Error::Fit(format!("coil {coil}: {e}")))?;
            let residual = &design * &solution - &target;
            rms[component] = (residual.norm_squared() / rows.len() as f64).sqrt();
            fitted[component] = solution
                .iter()
                .zip(EXPONENTS.iter())
                .map(|(c, &(i, j))| c / scale.powi(i as i32 + j as i32))
                .collect();
        }
        let [bx, by] = fitted;
        coils.push(Poly55Coil {
            name: coil.name().to_string(),
            bx,
            by,
            rms_residual_mt_per_a: rms,
        });
    }
    Ok(Poly55File {
        format: FORMAT.to_string(),
        units: "B per ampere in mT/A; x, y in mm, rig frame".to_string(),
        region_mm: region,
        source: format!("{source} ({} samples)", samples.len()),
        coil: coils,
    })
}

/// Field samples of any model on a square grid, as CSV in the format [`parse_samples_csv`] reads.
pub fn samples_csv(model: &dyn FieldModel, half_extent_um: f64, spacing_um: f64) -> String {
    let mut out = String::from("x_um,y_um,coil,bx_mt,by_mt\n");
    let n = (half_extent_um / spacing_um).floor() as i64;
    for j in -n..=n {
        for i in -n..=n {
            let (x, y) = (i as f64 * spacing_um, j as f64 * spacing_um);
            let fields = model.coil_fields(Vector2::new(x, y) * 1e-6);
            for coil in CoilId::ALL {
                let b = fields[coil.index()].b * 1e3;
                out.push_str(&format!(
                    "{x},{y},{},{:.9e},{:.9e}\n",
                    coil.name(),
                    b.x,
                    b.y
                ));
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exponents_follow_matlab_order() {
        assert_eq!(EXPONENTS[0], (0, 0));
        assert_eq!(EXPONENTS[1], (1, 0));
        assert_eq!(EXPONENTS[2], (0, 1));
        assert_eq!(EXPONENTS[7], (2, 1)); // p21
        assert_eq!(EXPONENTS[20], (0, 5)); // p05
    }

    #[test]
    fn fit_recovers_an_exact_polynomial() {
        // A known polynomial field for every coil; the fit must return it.
        let truth: [f64; TERMS] = std::array::from_fn(|k| (k as f64 * 0.37).sin() * 0.1);
        let mut samples = Vec::new();
        for j in -6..=6 {
            for i in -6..=6 {
                let (x, y) = (i as f64 * 0.7, j as f64 * 0.6);
                let (v, _, _) = evaluate(&truth, x, y);
                for coil in CoilId::ALL {
                    samples.push(FieldSampleRow {
                        x_um: x * 1e3,
                        y_um: y * 1e3,
                        coil,
                        bx_mt: v,
                        by_mt: -v,
                    });
                }
            }
        }
        let file = fit(&samples, "test").unwrap();
        for (a, b) in file.coil[2].bx.iter().zip(truth.iter()) {
            assert!((a - b).abs() < 1e-9 * (1.0 + b.abs()), "{a} vs {b}");
        }
        assert!(file.coil[0].rms_residual_mt_per_a[0] < 1e-10);
    }

    #[test]
    fn too_few_or_degenerate_samples_are_errors() {
        let at = |x_um: f64, coil| FieldSampleRow {
            x_um,
            y_um: 0.0,
            coil,
            bx_mt: 1.0,
            by_mt: 0.0,
        };
        // 30 samples for +x, all on one line: the surface is undetermined.
        let on_a_line: Vec<_> = (0..30).map(|i| at(i as f64, CoilId::PlusX)).collect();
        let err = fit(&on_a_line, "t").unwrap_err().to_string();
        assert!(
            err.contains("coil +x") && err.contains("do not determine"),
            "{err}"
        );
        // Five samples for one coil are too few.
        let few: Vec<_> = (0..5).map(|i| at(i as f64, CoilId::PlusX)).collect();
        let err = fit(&few, "t").unwrap_err().to_string();
        assert!(err.contains("coil +x: 5 samples"), "{err}");
    }

    #[test]
    fn csv_errors_name_the_line_and_column() {
        let err = parse_samples_csv("x_um,y_um,coil,bx_mt,by_mt\n0,0,+x,1,2\n0,zero,+x,1,2\n")
            .unwrap_err()
            .to_string();
        assert!(err.contains("line 3") && err.contains("y_um"), "{err}");
        let err = parse_samples_csv("x_um,y_um,bx_mt,by_mt\n")
            .unwrap_err()
            .to_string();
        assert!(err.contains("coil"), "{err}");
        let err = parse_samples_csv("x_um,y_um,coil,bx_mt,by_mt\n0,0,+z,1,2\n")
            .unwrap_err()
            .to_string();
        assert!(err.contains("+z"), "{err}");
    }

    #[test]
    fn current_column_scales_to_per_amp() {
        let rows = parse_samples_csv("coil,x_um,y_um,bx_mt,by_mt,current_a\n-y,1,2,3.2,-1.6,0.8\n")
            .unwrap();
        assert_eq!(rows[0].coil, CoilId::MinusY);
        assert!((rows[0].bx_mt - 4.0).abs() < 1e-12 && (rows[0].by_mt + 2.0).abs() < 1e-12);
    }
}

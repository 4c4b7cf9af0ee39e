//! The coil field model against the closed-form on-axis field, the reference values of
//! PHYSICS.md, Maxwell's equations and the rig's symmetry; the interpolated grid and the fitted
//! polynomial against the exact model; the force's quadratic form and polarity.

use microsteer::config::Config;
use microsteer::physics::poly55;
use microsteer::physics::solenoid_field::on_axis_thick_solenoid;
use microsteer::physics::{
    superpose, BeadModel, CoilGeometry, CoilId, Currents, FieldModel, GridField, Poly55Field,
    SolenoidField,
};
use nalgebra::{Matrix2, Rotation2, Vector2, Vector3};

fn exact() -> SolenoidField {
    SolenoidField::new(CoilGeometry::default(), 8, 8)
}

fn default_grid() -> std::sync::Arc<GridField> {
    let c = Config::default();
    GridField::solenoid(
        CoilGeometry::default(),
        8,
        8,
        c.reservoir_half_width_m(),
        c.field.grid_spacing_um * 1e-6,
    )
}

fn bead() -> BeadModel {
    let c = Config::default();
    BeadModel::new(&c.particle, &c.water, 100.0)
}

/// A deterministic spread of points over |x|, |y| <= half [m].
fn points(half: f64, n: usize) -> Vec<Vector2<f64>> {
    (0..n)
        .map(|k| {
            let u = ((k * 37 + 11) % 97) as f64 / 96.0 * 2.0 - 1.0;
            let v = ((k * 53 + 5) % 89) as f64 / 88.0 * 2.0 - 1.0;
            Vector2::new(u, v) * half
        })
        .collect()
}

fn one_coil(i_a: f64) -> Currents {
    Currents([i_a, 0.0, 0.0, 0.0])
}

#[test]
fn matches_the_closed_form_on_axis_field() {
    let g = CoilGeometry::default();
    let model = exact();
    // Points along the +x coil's axis, across the reservoir; distances to its faces.
    for x_mm in [-4.5, -2.0, 0.0, 1.0, 3.0, 4.9] {
        let x = x_mm * 1e-3;
        let closed = on_axis_thick_solenoid(&g, g.near_face_m - x, g.far_face_m() - x);
        let b = model.field_3d(CoilId::PlusX, Vector3::new(x, 0.0, 0.0));
        // Positive current: field points from the coil (+x) towards the centre, i.e. along -x.
        assert!(b.x < 0.0 && b.y.abs() < 1e-18 && b.z.abs() < 1e-18);
        let rel = (b.x.abs() - closed) / closed;
        assert!(rel.abs() < 1e-9, "x = {x_mm} mm: {rel:e}");
    }
}

#[test]
fn converges_in_the_filament_count() {
    let g = CoilGeometry::default();
    let closed = on_axis_thick_solenoid(&g, g.near_face_m, g.far_face_m());
    let mut errors = Vec::new();
    for n in [2, 4, 6, 8, 12] {
        let b = SolenoidField::new(g, n, n).field_3d(CoilId::PlusX, Vector3::zeros());
        errors.push((n, ((b.x.abs() - closed) / closed).abs()));
    }
    for pair in errors.windows(2) {
        assert!(
            pair[1].1 < pair[0].1 || pair[1].1 < 1e-13,
            "no convergence: {errors:?}"
        );
    }
    eprintln!("filaments n x n -> relative error at the centre: {errors:?}");
    let at_8 = errors.iter().find(|(n, _)| *n == 8).map(|e| e.1).unwrap();
    assert!(at_8 < 1e-9, "8 x 8 filaments: {at_8:e}");
    // Off the axis (no closed form): 8 x 8 agrees with 16 x 16.
    let p = Vector3::new(1.3e-3, -2.1e-3, 0.4e-3);
    let b8 = SolenoidField::new(g, 8, 8).field_3d(CoilId::PlusY, p);
    let b16 = SolenoidField::new(g, 16, 16).field_3d(CoilId::PlusY, p);
    assert!((b8 - b16).norm() / b16.norm() < 1e-9);
}

#[test]
fn reproduces_the_reference_values_of_physics_md() {
    let model = exact();
    let fields = model.coil_fields(Vector2::zeros());
    // |B| per amp 4.180 mT/A along the axis; 3.344 mT at 0.8 A.
    let b_per_amp = fields[CoilId::PlusX.index()].b;
    assert!(
        (b_per_amp.norm() * 1e3 - 4.180).abs() < 0.0005,
        "{b_per_amp:?}"
    );
    assert!(
        (b_per_amp.x * 1e3 + 4.180).abs() < 0.0005,
        "sign: B = (-4.18, 0) mT/A"
    );
    let s = superpose(&fields, &one_coil(0.8));
    assert!((s.b_t.norm() * 1e3 - 3.344).abs() < 0.0005);
    // grad(B^2) along the axis at 0.8 A: 1.863 mT^2/mm = 1.863e-3 T^2/m, towards the coil.
    let g = s.grad_b_squared();
    assert!((g.x - 1.863e-3).abs() < 0.0005e-3, "{g:?}");
    assert!(g.y.abs() < 1e-12);
    // About 191 um/s for a 100 um bead.
    let v = bead().terminal_velocity(bead().magnetic_force(&s));
    assert!((v.x * 1e6 - 191.0).abs() < 1.0, "{} um/s", v.x * 1e6);
}

#[test]
fn grad_b_squared_varies_over_the_field_of_view_as_physics_md_says() {
    // One coil at 0.8 A over the 2.4 x 1.8 mm field of view: about 35-46 % peak to peak.
    let grid = default_grid();
    let (mut lo, mut hi) = (f64::INFINITY, 0.0f64);
    for i in 0..=24 {
        for j in 0..=18 {
            let p = Vector2::new((i as f64 - 12.0) * 0.1e-3, (j as f64 - 9.0) * 0.1e-3);
            let s = superpose(&grid.coil_fields(p), &one_coil(0.8));
            let g = s.grad_b_squared().norm();
            lo = lo.min(g);
            hi = hi.max(g);
        }
    }
    let at_centre = superpose(&grid.coil_fields(Vector2::zeros()), &one_coil(0.8))
        .grad_b_squared()
        .norm();
    let spread = (hi - lo) / at_centre;
    eprintln!(
        "grad(B^2) over the field of view: {:.1} % peak to peak",
        spread * 100.0
    );
    assert!((0.33..=0.48).contains(&spread), "peak to peak {spread}");
}

#[test]
fn field_is_divergence_and_curl_free() {
    let model = exact();
    let h = 20e-6;
    for p in [
        Vector3::new(0.0, 0.0, 0.0),
        Vector3::new(1.2e-3, -0.7e-3, 0.0),
        Vector3::new(-3.0e-3, 2.5e-3, 0.8e-3),
        Vector3::new(4.0e-3, 4.0e-3, -1.5e-3),
    ] {
        for coil in CoilId::ALL {
            let f = |q: Vector3<f64>| model.field_3d(coil, q);
            // Jacobian by 4th-order central differences of the analytic field.
            let mut jac = nalgebra::Matrix3::zeros();
            for axis in 0..3 {
                let mut e = Vector3::zeros();
                e[axis] = h;
                let d = (f(p - 2.0 * e) - 8.0 * f(p - e) + 8.0 * f(p + e) - f(p + 2.0 * e))
                    / (12.0 * h);
                jac.set_column(axis, &d);
            }
            let scale = jac.norm();
            let div = jac.trace();
            let curl = Vector3::new(
                jac[(2, 1)] - jac[(1, 2)],
                jac[(0, 2)] - jac[(2, 0)],
                jac[(1, 0)] - jac[(0, 1)],
            );
            assert!(
                div.abs() < 1e-8 * scale,
                "div at {p:?} coil {coil}: {}",
                div / scale
            );
            assert!(curl.norm() < 1e-8 * scale, "curl at {p:?} coil {coil}");
        }
    }
}

#[test]
fn four_coils_share_the_ninety_degree_symmetry() {
    // Coil +y at R p is coil +x at p turned by 90 degrees; likewise -x (180) and -y (270).
    let model = exact();
    let quarter = Rotation2::new(std::f64::consts::FRAC_PI_2);
    for p in points(4.5e-3, 12) {
        let reference = model.field_in_plane(CoilId::PlusX, p);
        for (k, coil) in [CoilId::PlusY, CoilId::MinusX, CoilId::MinusY]
            .into_iter()
            .enumerate()
        {
            let turn = quarter.powf(k as f64 + 1.0);
            let b = model.field_in_plane(coil, turn * p);
            let expected = turn * reference;
            assert!(
                (b - expected).norm() < 1e-12 * reference.norm(),
                "{coil} at {p:?}"
            );
        }
    }
}

#[test]
fn grid_matches_the_exact_model() {
    // The interpolation error stated in grid_field.rs.
    let model = exact();
    let grid = default_grid();
    let centre = model.coil_fields(Vector2::zeros())[0];
    let (b0, g0) = (centre.b.norm(), centre.grad.norm());
    let (mut worst_b, mut worst_g) = (0.0f64, 0.0f64);
    for p in points(4.95e-3, 300) {
        let (e, a) = (model.coil_fields(p), grid.coil_fields(p));
        for c in 0..4 {
            worst_b = worst_b.max((e[c].b - a[c].b).norm() / b0);
            worst_g = worst_g.max((e[c].grad - a[c].grad).norm() / g0);
        }
    }
    eprintln!("grid vs exact: field {worst_b:.1e}, gradient {worst_g:.1e} (relative to the centre values)");
    assert!(worst_b < 1e-7, "field error {worst_b:e}");
    assert!(worst_g < 1e-6, "gradient error {worst_g:e}");
}

#[test]
fn gradients_are_consistent_with_the_field() {
    // The grid's interpolated gradient equals the derivative of its interpolated field.
    let grid = default_grid();
    let h = 1e-6;
    for p in points(4e-3, 20) {
        for (c, unit) in grid.coil_fields(p).iter().enumerate() {
            let f = |q: Vector2<f64>| grid.coil_fields(q)[c].b;
            let mut numeric = Matrix2::zeros();
            for axis in 0..2 {
                let mut e = Vector2::zeros();
                e[axis] = h;
                numeric.set_column(axis, &((f(p + e) - f(p - e)) / (2.0 * h)));
            }
            let rel = (numeric - unit.grad).norm() / unit.grad.norm();
            assert!(rel < 1e-5, "coil {c} at {p:?}: {rel:e}");
        }
    }
}

#[test]
fn force_is_a_quadratic_form_of_the_currents_and_even() {
    let grid = default_grid();
    let b = bead();
    for (k, p) in points(1.5e-3, 10).into_iter().enumerate() {
        let fields = grid.coil_fields(p);
        let q = b.force_matrices(&fields);
        let i = Currents([
            0.3 - 0.05 * k as f64,
            -0.2,
            0.1 * (k % 3) as f64,
            0.6 - 0.1 * k as f64,
        ]);
        let iv = nalgebra::Vector4::from(i.0);
        let direct = b.magnetic_force(&superpose(&fields, &i));
        let quad = Vector2::new(
            (iv.transpose() * q[0] * iv)[0],
            (iv.transpose() * q[1] * iv)[0],
        );
        assert!((direct - quad).norm() < 1e-9 * direct.norm().max(1e-15));
        let mirrored = b.magnetic_force(&superpose(&fields, &Currents(i.0.map(|x| -x))));
        assert!(
            (mirrored - direct).norm() < 1e-12 * direct.norm().max(1e-15),
            "F(I) = F(-I)"
        );
    }
}

#[test]
fn polarity_of_two_orthogonal_coils_matters() {
    // PHYSICS.md: +x and +y at 0.8 A give 0.71 x the one-coil force with the same sign and
    // 2.12 x with opposite signs.
    let fields = exact().coil_fields(Vector2::zeros());
    let b = bead();
    let force = |i: [f64; 4]| b.magnetic_force(&superpose(&fields, &Currents(i))).norm();
    let one = force([0.8, 0.0, 0.0, 0.0]);
    let same = force([0.8, 0.0, 0.8, 0.0]) / one;
    let opposite = force([0.8, 0.0, -0.8, 0.0]) / one;
    assert!((same - 0.707).abs() < 0.005, "same sign: {same}");
    assert!(
        (opposite - 2.121).abs() < 0.005,
        "opposite sign: {opposite}"
    );
}

#[test]
fn fitted_poly55_reproduces_the_solenoid_over_the_field_of_view() {
    // The thesis's way: sample a field (here the exact model, standing in for FEM), fit Poly55,
    // and use it as the field model.
    let model = exact();
    let csv = poly55::samples_csv(&model, 1500.0, 150.0);
    let rows = poly55::parse_samples_csv(&csv).unwrap();
    let file = poly55::fit(&rows, "solenoid samples").unwrap();
    let text = toml::to_string(&file).unwrap();
    let fitted = Poly55Field::parse_toml(&text).unwrap();
    let centre = model.coil_fields(Vector2::zeros())[0];
    let (mut worst_b, mut worst_g) = (0.0f64, 0.0f64);
    for p in points(1.4e-3, 100) {
        let (e, a) = (model.coil_fields(p), fitted.coil_fields(p));
        for c in 0..4 {
            worst_b = worst_b.max((e[c].b - a[c].b).norm() / centre.b.norm());
            worst_g = worst_g.max((e[c].grad - a[c].grad).norm() / centre.grad.norm());
        }
    }
    eprintln!("poly55 fit vs exact: field {worst_b:.1e}, gradient {worst_g:.1e}");
    assert!(worst_b < 1e-6, "field {worst_b:e}");
    assert!(worst_g < 2e-5, "gradient {worst_g:e}");
}

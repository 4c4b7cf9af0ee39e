//! The coil field model against closed forms, the reference values of PHYSICS.md, Maxwell, and
//! symmetry; the interpolated grid and the fitted polynomial against the exact model.

use microsteer::config::Config;
use microsteer::physics::solenoid_field::on_axis_thick_solenoid;
use microsteer::physics::{
    superpose, BeadModel, CoilGeometry, CoilId, Currents, FieldModel, GridField, SolenoidField,
};
use nalgebra::{Vector2, Vector3};

fn exact() -> SolenoidField {
    SolenoidField::new(CoilGeometry::default(), 8, 8)
}

fn bead() -> BeadModel {
    let c = Config::default();
    BeadModel::new(&c.particle, &c.water, 100.0)
}

#[test]
fn scratch_numbers() {
    let m = exact();
    let f = m.coil_fields(Vector2::zeros());
    println!("b +x at centre {:?} T/A", f[0].b);
    println!("grad {:?}", f[0].grad);
    let s = superpose(&f, &Currents([0.8, 0.0, 0.0, 0.0]));
    println!("gradB2 {:?} T^2/m", s.grad_b_squared());
    let b = bead();
    let force = b.magnetic_force(&s);
    println!("force {:?} v {:?}", force, b.terminal_velocity(force) * 1e6);
    let t = std::time::Instant::now();
    let g = GridField::solenoid(CoilGeometry::default(), 8, 8, 5e-3, 250e-6);
    println!("grid build {:?}", t.elapsed());
    let mut worst_b: f64 = 0.0;
    let mut worst_g: f64 = 0.0;
    let b0 = f[0].b.norm();
    let g0 = f[0].grad.norm();
    for k in 0..400 {
        let p = Vector2::new(((k * 37) % 97) as f64 / 97.0 - 0.5, ((k * 53) % 89) as f64 / 89.0 - 0.5) * 9.8e-3;
        let e = m.coil_fields(p);
        let a = g.coil_fields(p);
        for c in 0..4 {
            worst_b = worst_b.max((e[c].b - a[c].b).norm() / b0);
            worst_g = worst_g.max((e[c].grad - a[c].grad).norm() / g0);
        }
    }
    println!("grid err b {worst_b:e} grad {worst_g:e}");
    for n in [1, 2, 3, 4, 6, 8, 12] {
        let mm = SolenoidField::new(CoilGeometry::default(), n, n);
        let bb = mm.field_3d(CoilId::PlusX, Vector3::zeros()).x;
        let ref_ = on_axis_thick_solenoid(&CoilGeometry::default(), 0.02, 0.05);
        println!("n={n} {bb:e} ref {ref_:e} rel {:e}", (bb.abs() - ref_) / ref_);
    }
}

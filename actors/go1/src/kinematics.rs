//! Leg kinematics of the Go1 in the hip frame (trunk axes, origin at the abduction
//! axis): thigh and shank 0.213 m, the leg plane 0.08 m to the side (FACTS.md §1.3).

/// Thigh and shank length (m).
pub const LINK: f64 = 0.213;
/// Lateral offset of the leg plane from the abduction axis (m), before the side's sign.
pub const LEG_OFFSET: f64 = 0.08;
/// Leg order FR, FL, RR, RL: +1 for left legs, -1 for right legs.
pub const SIDE: [f64; 4] = [-1.0, 1.0, -1.0, 1.0];
/// +1 for front legs, -1 for rear legs.
pub const FRONT: [f64; 4] = [1.0, 1.0, -1.0, -1.0];
/// The home pose of one leg (abduction, hip, knee); the foot 0.2648 m under the hip.
pub const HOME_LEG: [f64; 3] = [0.0, 0.9, -1.8];

/// Foot position `[x, y, z]` in the hip frame for joint angles `q` of a leg on `side`.
pub fn foot(q: [f64; 3], side: f64) -> [f64; 3] {
    let [ab, hip, knee] = q;
    let d = LEG_OFFSET * side;
    let x = -LINK * hip.sin() - LINK * (hip + knee).sin();
    let z_leg = -LINK * hip.cos() - LINK * (hip + knee).cos();
    [x, d * ab.cos() - z_leg * ab.sin(), d * ab.sin() + z_leg * ab.cos()]
}

/// Joint angles that put the foot at `p` (hip frame); a target out of reach is clamped
/// to the nearest reachable leg length.
pub fn inverse(p: [f64; 3], side: f64) -> [f64; 3] {
    let [x, y, z] = p;
    let d = LEG_OFFSET * side;
    let h = (y * y + z * z - d * d).max(1e-6).sqrt();
    let ab = z.atan2(y) - (-h).atan2(d);
    let c = ((x * x + h * h - 2.0 * LINK * LINK) / (2.0 * LINK * LINK)).clamp(-1.0, 1.0);
    let knee = -c.acos();
    let hip = (-x).atan2(h) - (LINK * knee.sin()).atan2(LINK + LINK * knee.cos());
    [ab, hip, knee]
}

/// The 3x3 Jacobian d foot / d q (rows x, y, z), by central differences of `foot`.
pub fn jacobian(q: [f64; 3], side: f64) -> [[f64; 3]; 3] {
    let e = 1e-6;
    let mut j = [[0.0; 3]; 3];
    for c in 0..3 {
        let (mut a, mut b) = (q, q);
        a[c] += e;
        b[c] -= e;
        let (fa, fb) = (foot(a, side), foot(b, side));
        for r in 0..3 {
            j[r][c] = (fa[r] - fb[r]) / (2.0 * e);
        }
    }
    j
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn home_pose_puts_the_foot_under_the_hip() {
        let p = foot(HOME_LEG, -1.0);
        assert!(p[0].abs() < 1e-9 && (p[1] + 0.08).abs() < 1e-9 && (p[2] + 0.2648).abs() < 1e-4, "{p:?}");
        let q = inverse([0.0, -0.08, -2.0 * LINK * 0.9f64.cos()], -1.0);
        for (a, b) in q.iter().zip(HOME_LEG) {
            assert!((a - b).abs() < 1e-6, "{q:?}");
        }
    }

    #[test]
    fn inverse_inverts_foot_on_both_sides() {
        for side in [-1.0, 1.0] {
            for p in [[0.05, 0.08 * side, -0.25], [-0.06, 0.1 * side, -0.22], [0.1, 0.06 * side, -0.3]] {
                let f = foot(inverse(p, side), side);
                for (a, b) in f.iter().zip(p) {
                    assert!((a - b).abs() < 1e-9, "side {side}: {p:?} -> {f:?}");
                }
            }
        }
    }
}

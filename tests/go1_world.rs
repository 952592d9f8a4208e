//! The Go1 world: our MJCF against the robot's facts, standing under PD, the naive
//! policy walking, and each robot property changing the dynamics the expected way.

use dmcm_actors::go1::rollout::rollout;
use dmcm_actors::go1::world::home_pose;
use dmcm_actors::go1::{
    Command, NaiveTrot, RobotProperties, Spawner, Terrain, TerrainKind, TerrainSet, TrotParams, World,
};

fn flat() -> Terrain {
    Terrain::generate(TerrainSet::Dynamics, 0, 0).unwrap()
}

fn terrain(label: &str) -> Terrain {
    let id = dmcm_actors::go1::terrain::terrain_set(TerrainSet::Dynamics)
        .unwrap()
        .iter()
        .find(|s| s.label() == label)
        .unwrap()
        .id;
    Terrain::generate(TerrainSet::Dynamics, id, 0).unwrap()
}

/// Trunk heights over `seconds` of holding the home pose.
fn stand(props: RobotProperties, seconds: f64) -> (World, Vec<f64>) {
    let mut w = World::new(flat(), props).unwrap();
    let mut heights = vec![];
    for _ in 0..(seconds / 0.02) as usize {
        w.step(&home_pose());
        heights.push(w.base_position()[2]);
    }
    (w, heights)
}

#[test]
fn the_mjcf_matches_the_robots_facts() {
    let w = World::new(flat(), RobotProperties::default()).unwrap();
    let m = w.data.model();
    let total: f64 = m.body_mass().iter().sum();
    assert!((total - 12.743).abs() < 1e-3, "total mass {total}");
    assert_eq!((m.ffi().nq, m.ffi().nv, m.ffi().nu), (19, 18, 12));
    // Thigh and shank: the calf body sits 0.213 below the thigh, the foot 0.213 below the knee.
    let calf = m.body("FR_calf").unwrap().id;
    assert!((m.body_pos()[calf][2] + 0.213).abs() < 1e-9);
    let foot = m.site("FR").unwrap().id;
    assert!((m.site_pos()[foot][2] + 0.213).abs() < 1e-9);
    assert!((w.physics_dt() - 0.005).abs() < 1e-12 && w.substeps() == 4);
}

#[test]
fn it_stands_under_pd_at_the_home_pose() {
    let (w, h) = stand(RobotProperties::default(), 10.0);
    let settled = &h[50..];
    let (lo, hi) = settled.iter().fold((f64::MAX, f64::MIN), |(a, b), &x| (a.min(x), b.max(x)));
    assert!(hi - lo < 0.02, "trunk height varied {:.4} m over 9 s ({lo:.3}..{hi:.3})", hi - lo);
    assert!(lo > 0.15 && !w.fallen(), "trunk at {lo:.3} m");
}

fn walk(t: Terrain, seconds: f64) -> dmcm_actors::go1::rollout::RolloutStats {
    let mut w = World::new(t, RobotProperties::default()).unwrap();
    let mut p = NaiveTrot::new(TrotParams::default());
    let cmd = Command { vx: 0.5, ..Default::default() };
    let s =
        rollout(&mut w, &mut p, &cmd.into(), &mut Spawner::course_start(), (seconds / 0.02) as u64, false).unwrap().1;
    eprintln!("{} over {seconds} s: {s:?}", w.terrain.spec.label());
    s
}

#[test]
fn the_naive_policy_walks_on_flat_ground() {
    let s = walk(flat(), 40.0);
    assert_eq!(s.falls, 0, "{s:?}");
    assert!(s.distance_m >= 4.0, "{s:?}");
}

#[test]
fn the_naive_policy_walks_on_waves() {
    let t = terrain("wavy-0.04x2");
    assert_eq!(t.spec.kind, TerrainKind::Wavy);
    let s = walk(t, 40.0);
    assert_eq!(s.falls, 0, "{s:?}");
    assert!(s.distance_m >= 1.0, "{s:?}");
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

#[test]
fn a_heavier_payload_gives_a_lower_trunk() {
    let (_, light) = stand(RobotProperties::default(), 3.0);
    let (_, heavy) = stand(RobotProperties { payload_kg: 4.0, ..Default::default() }, 3.0);
    let (a, b) = (mean(&light[100..]), mean(&heavy[100..]));
    assert!(b < a - 0.005, "trunk at {a:.4} m with no payload, {b:.4} m with 4 kg");
}

/// Mean |q_des - q| over the last two seconds of standing.
fn tracking_error(props: RobotProperties) -> f64 {
    let mut w = World::new(flat(), props).unwrap();
    let mut err = vec![];
    for k in 0..150 {
        w.step(&home_pose());
        if k >= 50 {
            let s = w.state();
            err.push(s.q.iter().zip(home_pose()).map(|(q, d)| (q - d).abs()).sum::<f64>() / 12.0);
        }
    }
    mean(&err)
}

#[test]
fn a_lower_kp_gives_a_larger_tracking_error() {
    let soft = tracking_error(RobotProperties { kp: 15.5, ..Default::default() });
    let stiff = tracking_error(RobotProperties { kp: 24.5, ..Default::default() });
    assert!(soft > stiff * 1.2, "tracking error {soft:.4} rad at Kp 15.5, {stiff:.4} rad at Kp 24.5");
}

#[test]
fn an_action_delay_shifts_the_applied_target() {
    // 10 ms at the 5 ms physics step: the PD controller sees each target 2 steps late.
    let mut w = World::new(flat(), RobotProperties { action_delay_s: 0.01, ..Default::default() }).unwrap();
    assert_eq!(w.pd.delay_steps(), 2);
    let home = home_pose();
    let mut bent = home;
    bent[2] = -2.0;
    let applied: Vec<f64> = (0..4).map(|_| w.pd.applied(&bent)[2]).collect();
    assert_eq!(applied, vec![home[2], home[2], -2.0, -2.0]);
    let none = World::new(flat(), RobotProperties::default()).unwrap();
    assert_eq!(none.pd.delay_steps(), 0);
}

#[test]
fn a_lower_torque_limit_clips_the_torques() {
    let limit = 3.0;
    let (w, weak) = stand(RobotProperties { torque_limit: limit, ..Default::default() }, 2.0);
    let peak = w.data.ctrl().iter().fold(0.0f64, |m, t| m.max(t.abs()));
    assert!(peak <= limit + 1e-9, "torque {peak} over the limit {limit}");
    let (_, strong) = stand(RobotProperties::default(), 2.0);
    // The knees need about 5 N m to hold the trunk: at 3 N m they give way.
    assert!(weak.last().unwrap() < &(strong.last().unwrap() - 0.02), "{:?} vs {:?}", weak.last(), strong.last());
}

/// Runs one command for `seconds` from the course start: (world displacement x, y, turned
/// heading in rad, falls).
fn follow(cmd: Command, seconds: f64) -> (f64, f64, f64, u64) {
    let mut w = World::new(flat(), RobotProperties::default()).unwrap();
    let mut p = NaiveTrot::new(TrotParams::default());
    let (mut heading, mut falls) = (0.0, 0);
    w.reset().unwrap();
    let mut s = w.state();
    for _ in 0..(seconds / 0.02) as usize {
        w.step(&p.act_on(&s, &cmd));
        s = w.state();
        heading += s.ang_vel[2] * 0.02;
        falls += w.fallen() as u64;
    }
    let [x, y, _] = w.base_position();
    eprintln!("{cmd:?}: x {x:.2} y {y:.2} heading {heading:.2} falls {falls}");
    (x, y, heading, falls)
}

#[test]
fn the_naive_policy_walks_sideways_and_turns_on_command() {
    let (x, y, _, falls) = follow(Command { vy: 0.4, ..Default::default() }, 10.0);
    assert!(y > 2.0 && x.abs() < 0.25 * y && falls == 0, "sideways: x {x:.2} y {y:.2}, {falls} falls");
    let (_, y, _, falls) = follow(Command { vy: -0.4, ..Default::default() }, 10.0);
    assert!(y < -2.0 && falls == 0, "sideways to the right: y {y:.2}, {falls} falls");
    let (_, _, turned, falls) = follow(Command { yaw_rate: 1.5, ..Default::default() }, 4.0);
    assert!(turned > 3.0 && falls == 0, "turning left: {turned:.2} rad in 4 s, {falls} falls");
    let (_, _, turned, falls) = follow(Command { vx: 0.5, yaw_rate: -1.0, ..Default::default() }, 4.0);
    assert!(turned < -2.0 && falls == 0, "walking and turning right: {turned:.2} rad in 4 s, {falls} falls");
}

#[test]
fn a_start_on_terrain_stands_on_the_features_not_inside_them() {
    let lay = dmcm_actors::go1::terrain::layout().unwrap();
    let mut spawner = Spawner::new(dmcm_actors::go1::Spawn::OnTerrain, lay, TerrainKind::StairsUp, 3);
    let mut w = World::new(terrain("stairs_up-0.09"), RobotProperties::default()).unwrap();
    let mut standing = 0;
    for _ in 0..20 {
        let pose = spawner.draw();
        w.reset_to(pose).unwrap();
        let [x, y, z] = w.base_position();
        assert_eq!((x, y), (pose.x, pose.y));
        let ground = w.terrain.height_at(x, y);
        assert!(ground > 0.09, "start {pose:?} is on the stairs, ground {ground:.2} m");
        assert!(z - ground > 0.27, "trunk {:.3} m over the ground at the start", z - ground);
        let heading = 2.0 * w.data.qpos()[6].atan2(w.data.qpos()[3]);
        let d =
            (heading - pose.yaw + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI) - std::f64::consts::PI;
        assert!(d.abs() < 1e-9, "heading {heading:.2} for a start at {:.2}", pose.yaw);
        // The trot stepping in place for 1 s, as a rollout starts.
        let mut p = NaiveTrot::new(TrotParams::default());
        for _ in 0..50 {
            let q = p.act_on(&w.state(), &Command::default());
            w.step(&q);
        }
        standing += !w.fallen() as usize;
    }
    // A start across a step edge may still tip over (a fall like any other).
    assert!(standing >= 16, "{standing} of 20 starts on stairs stand after 1 s");
}

#[test]
fn feet_touch_the_ground_standing_and_lift_in_the_trot() {
    let (mut w, _) = stand(RobotProperties::default(), 2.0);
    let h = w.foot_heights();
    assert!(h.iter().all(|&h| h.abs() < 0.005), "standing feet at {h:?}");
    assert_eq!(w.foot_contacts(), [true; 4]);
    // On stairs the height is over the step under the foot, not over the floor.
    let mut w = World::new(terrain("stairs_up-0.09"), RobotProperties::default()).unwrap();
    w.reset_to(dmcm_actors::go1::StartPose { x: 3.0, y: 0.0, yaw: 0.0 }).unwrap();
    for _ in 0..50 {
        w.step(&home_pose());
    }
    // Across two steps some feet stand on their tread; none is inside a step.
    let h = w.foot_heights();
    assert!(h.iter().any(|&h| h.abs() < 0.005) && h.iter().all(|&h| h > -0.005), "feet on the stairs: {h:?}");
    // Trotting on flat ground: each foot is off the ground part of the time, and lifts.
    let mut w = World::new(flat(), RobotProperties::default()).unwrap();
    let mut p = NaiveTrot::new(TrotParams::default());
    let cmd = Command { vx: 0.5, vy: 0.0, yaw_rate: 0.0 };
    let (mut airborne, mut highest) = ([0u32; 4], [0.0f64; 4]);
    for _ in 0..250 {
        let s = w.state();
        w.step(&p.act_on(&s, &cmd));
        for (f, (&c, &h)) in w.foot_contacts().iter().zip(&w.foot_heights()).enumerate() {
            airborne[f] += !c as u32;
            highest[f] = highest[f].max(h);
        }
    }
    for f in 0..4 {
        assert!((50..200).contains(&airborne[f]), "foot {f} in the air {} of 250 steps", airborne[f]);
        assert!(highest[f] > 0.02, "foot {f} lifted at most {:.3} m", highest[f]);
    }
}

#[test]
fn the_joint_ranges_are_the_mjcfs_and_only_fallen_legs_collide() {
    let w = World::new(flat(), RobotProperties::default()).unwrap();
    // Hip, thigh, knee of each leg as in data/go1/go1.xml.
    for leg in 0..4 {
        assert_eq!(w.joint_ranges()[3 * leg], [-0.863, 0.863]);
        assert_eq!(w.joint_ranges()[3 * leg + 1], [-0.686, 4.501]);
        assert_eq!(w.joint_ranges()[3 * leg + 2], [-2.818, -0.888]);
    }
    // Dropped onto its feet: four feet on the ground, each with tens of newtons, and no
    // collision (the foot spheres are not counted).
    let mut w = World::new(flat(), RobotProperties::default()).unwrap();
    for _ in 0..5 {
        w.step(&home_pose());
    }
    assert_eq!(w.foot_contacts(), [true; 4]);
    assert_eq!(w.leg_collision_bodies(), [false; 8]);
    // Held at the home pose under PD (Kp 20) the trunk sags to about 0.21 m and the rear
    // knees come down to the ground: exactly the two rear calves collide.
    let (standing, _) = stand(RobotProperties::default(), 2.0);
    assert_eq!(standing.leg_collision_bodies(), [false, false, false, false, false, true, false, true]);
    assert_eq!(standing.leg_collisions(), 2);
    // Laid on its right side: the right legs' thighs and calves are on the ground.
    let mut w = World::new(flat(), RobotProperties::default()).unwrap();
    let qp = w.data.qpos_mut();
    qp[2] = 0.12;
    let half = 0.5 * std::f64::consts::FRAC_PI_2;
    qp[3..7].copy_from_slice(&[half.cos(), -half.sin(), 0.0, 0.0]);
    let most = (0..50)
        .map(|_| {
            w.step(&home_pose());
            w.leg_collisions()
        })
        .max()
        .unwrap();
    assert!((1..=8).contains(&most), "{most} of 8 leg bodies collided while lying on its side");
}

/// A knee swung at 6 rad/s (bending, away from its limit) with the trunk held in the air and the PD nearly off: how
/// fast the swing is after 0.1 s under a joint model.
fn knee_speed_after_a_swing(joints: dmcm_actors::go1::JointModel) -> f64 {
    let props = RobotProperties { kp: 1e-6, kd: 0.0, joints, ..RobotProperties::default() };
    let mut w = World::new(flat(), props).unwrap();
    // FR knee: joint 2 (qvel index 6 + 2 after the free joint's six).
    let hold = |w: &mut World| {
        let qp = w.data.qpos_mut();
        qp[2] = 2.0;
        let qv = w.data.qvel_mut();
        qv[..6].fill(0.0);
    };
    hold(&mut w);
    w.data.qvel_mut()[8] = -6.0;
    let q = w.state().q;
    for _ in 0..5 {
        w.step(&q);
        hold(&mut w);
    }
    w.data.qvel()[8].abs()
}

#[test]
fn a_drawn_joint_model_reaches_the_mujoco_model_a_damped_knee_slows_faster_and_a_weak_motor_pushes_less() {
    use dmcm_actors::go1::properties::NOMINAL_JOINTS;
    let nominal = knee_speed_after_a_swing(NOMINAL_JOINTS);
    let damped = knee_speed_after_a_swing(dmcm_actors::go1::JointModel { damping: 2.0, ..NOMINAL_JOINTS });
    let rubbing = knee_speed_after_a_swing(dmcm_actors::go1::JointModel { friction_loss: 0.6, ..NOMINAL_JOINTS });
    // The calf and its armature weigh about 0.012 kg m^2: under the nominal damping of
    // 0.1 the swing decays with a time constant of about 0.12 s (to some 0.44 of itself
    // in 0.1 s); under 2, of 6 ms (gone); a friction loss of 0.6 N m brakes it by about
    // 50 rad/s^2 more.
    let all = format!("nominal {nominal}, damped {damped}, rubbing {rubbing}");
    assert!(nominal > 2.0, "the nominal joint keeps part of its swing: {all}");
    assert!(damped < 0.1 * nominal, "damping 2 against 0.1: {all}");
    assert!(rubbing < 0.5 * nominal, "friction loss 0.6 against 0.1: {all}");
    // Motor strength: the PD's torque before its clip scales with it (read after four
    // physics steps, in which the weaker knee moved less: near 0.8, not exactly).
    let torque = |strength: f64| {
        let props = RobotProperties {
            joints: dmcm_actors::go1::JointModel { motor_strength: strength, ..NOMINAL_JOINTS },
            ..RobotProperties::default()
        };
        let mut w = World::new(flat(), props).unwrap();
        let mut q = home_pose();
        q[2] += 0.1;
        w.step(&q);
        w.data.ctrl()[2]
    };
    let (full, weak) = (torque(1.0), torque(0.8));
    assert!(full.abs() > 0.5 && (weak / full - 0.8).abs() < 0.1, "{weak} against {full}");
}

#[test]
fn the_elevation_set_after_compiling_is_the_one_the_xml_would_carry() {
    use dmcm_actors::go1::world::compile_from_full_xml;
    for label in ["wavy-0.04x1", "slope_up-0.2", "rough-0.05", "rough-0.08"] {
        let t = terrain(label);
        let set = dmcm_actors::go1::compile(&t, &RobotProperties::default()).unwrap();
        let parsed = compile_from_full_xml(&t, &RobotProperties::default()).unwrap();
        assert_eq!(set.hfield_data(), parsed.hfield_data(), "{label}");
        assert_eq!(set.hfield_size(), parsed.hfield_size(), "{label}");
        assert!(set.hfield_data().iter().any(|&v| v > 0.5), "{label}: a field with relief");
    }
}

//! Depth cameras fixed in the world, ray-cast through parry against the observed
//! colliders only (the paper segments the object), fused into one coloured cloud
//! with seeded depth noise, and reduced by farthest point sampling.
//!
//! Rays are cast only through the pixels inside the projection of the observed
//! colliders' bounding boxes, which leaves the result unchanged (no other ray
//! could hit them) and saves most of the work.

use crate::convert::{vec_from_glam, vec_to_glam};
use crate::se3::Pose;
use crate::world::World;
use nalgebra::{Point3, Vector3};
use rand::Rng;
use rand_distr::StandardNormal;
use rapier3d::parry::query::Ray;
use rapier3d::parry::shape::FeatureId;
use rapier3d::prelude::ColliderHandle;

/// A pinhole depth camera: looks along its local +z, x to the right, y down.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    pub pose: Pose,
    /// Focal length in pixels.
    pub focal: f64,
    pub width: u32,
    pub height: u32,
    /// Farthest depth it measures (m).
    pub max_depth: f64,
}

impl Camera {
    /// A camera at `eye` looking at `target`, with `up` roughly up in the image.
    pub fn look_at(
        eye: Point3<f64>,
        target: Point3<f64>,
        up: Vector3<f64>,
        focal: f64,
        width: u32,
        height: u32,
    ) -> Self {
        let z = (target - eye).normalize();
        let x = z.cross(&up).normalize(); // image right
        let y = z.cross(&x); // image down
        let r = nalgebra::Rotation3::from_matrix_unchecked(nalgebra::Matrix3::from_columns(&[x, y, z]));
        let pose = Pose::from_parts(eye.coords.into(), nalgebra::UnitQuaternion::from_rotation_matrix(&r));
        Self { pose, focal, width, height, max_depth: 5.0 }
    }

    /// Pixel coordinates of a world point, if it lies in front of the camera.
    fn project(&self, p: &Point3<f64>) -> Option<(f64, f64)> {
        let c = self.pose.inverse_transform_point(p);
        (c.z > 1e-6).then(|| {
            (self.focal * c.x / c.z + 0.5 * self.width as f64, self.focal * c.y / c.z + 0.5 * self.height as f64)
        })
    }

    /// The unit ray direction, in the world, through the centre of pixel (u, v).
    fn ray_direction(&self, u: u32, v: u32) -> Vector3<f64> {
        let x = (u as f64 + 0.5 - 0.5 * self.width as f64) / self.focal;
        let y = (v as f64 + 0.5 - 0.5 * self.height as f64) / self.focal;
        self.pose.rotation * Vector3::new(x, y, 1.0).normalize()
    }
}

/// Four cameras on a tetrahedron around `centre` at `distance`, so that an object
/// in any orientation is seen from several sides (NP turns the scene anywhere).
pub fn tetrahedral_rig(centre: Point3<f64>, distance: f64, focal: f64, width: u32, height: u32) -> Vec<Camera> {
    let dirs = [
        Vector3::new(1.0, 1.0, 1.0),
        Vector3::new(-1.0, -1.0, 1.0),
        Vector3::new(-1.0, 1.0, -1.0),
        Vector3::new(1.0, -1.0, -1.0),
    ];
    dirs.iter()
        .map(|d| {
            let eye = centre + d.normalize() * distance;
            let up = if d.z > 0.0 { Vector3::z() } else { -Vector3::z() };
            Camera::look_at(eye, centre, up, focal, width, height)
        })
        .collect()
}

/// One observed point: position and colour in [0, 1].
pub type ColouredPoint = [f64; 6];

/// Where a camera ray met an observed collider, for the task to colour it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hit {
    /// The noise-free hit point (world).
    pub point: Point3<f64>,
    /// The ray's unit direction (world).
    pub ray_dir: Vector3<f64>,
    /// The feature hit, of the sub-shape hit (for a triangle mesh, of the triangle:
    /// its front face, back face, an edge or a vertex).
    pub feature: FeatureId,
    /// The sub-shape hit: for a triangle mesh, the triangle's index (0 for a shape
    /// without parts).
    pub subshape: u32,
}

/// Casts every camera's rays against `observed` and returns the hit points with
/// their colours (given by `colour` from the collider and the [`Hit`]) and
/// Gaussian depth noise of `depth_noise` metres along the ray.
pub fn capture<R: Rng + ?Sized>(
    world: &World,
    cameras: &[Camera],
    observed: &[ColliderHandle],
    colour: &dyn Fn(ColliderHandle, &Hit) -> [f64; 3],
    depth_noise: f64,
    rng: &mut R,
) -> Vec<ColouredPoint> {
    let colliders: Vec<_> = observed.iter().map(|h| (*h, &world.physics.colliders[*h])).collect();
    let mut points = Vec::new();
    for cam in cameras {
        let Some((u0, u1, v0, v1)) = pixel_window(cam, &world.frame, &colliders) else { continue };
        // Colliders live in task coordinates (see `world`): cast the ray there.
        let origin =
            vec_to_glam(&world.frame.inverse_transform_point(&Point3::from(cam.pose.translation.vector)).coords);
        for v in v0..v1 {
            for u in u0..u1 {
                let dir = cam.ray_direction(u, v);
                let ray = Ray::new(origin, vec_to_glam(&world.frame.inverse_transform_vector(&dir)));
                let mut best: Option<(f32, FeatureId, u32, ColliderHandle)> = None;
                for (h, c) in &colliders {
                    if let Some(hit) = c.shape().cast_ray_and_get_normal(c.position(), &ray, cam.max_depth as f32, true)
                    {
                        if best.is_none_or(|(b, ..)| hit.time_of_impact < b) {
                            best = Some((hit.time_of_impact, hit.feature, hit.subshape, *h));
                        }
                    }
                }
                if let Some((toi, feature, subshape, h)) = best {
                    let point = Point3::from(cam.pose.translation.vector + dir * toi as f64);
                    let noise: f64 = rng.sample(StandardNormal);
                    let p = point + dir * (noise * depth_noise);
                    let rgb = colour(h, &Hit { point, ray_dir: dir, feature, subshape });
                    points.push([p.x, p.y, p.z, rgb[0], rgb[1], rgb[2]]);
                }
            }
        }
    }
    points
}

/// Where [`render`] draws the floor: below every table's top (z = 0), so that the two
/// never share a depth.
const FLOOR_BELOW_TABLE: f64 = -0.03;

/// A sphere drawn into a [`render`]ed image (an end effector): centre (world), radius
/// (m) and colour.
pub type Marker = (Point3<f64>, f64, [f64; 3]);

/// An RGB image of `world` seen by `camera`, for people (videos of episodes): the
/// observed colliders in their task colours (`colour`), every other collider but
/// sensors grey, `markers` as spheres, a floor 3 cm below the task frame's table plane
/// (z = 0, which tables' tops share) in two shades of a 5 cm checker, a plain
/// background; lit from the camera. Row-major
/// `[height][width][3]` bytes. Nothing is drawn from a random stream.
pub fn render(
    world: &World,
    camera: &Camera,
    observed: &[ColliderHandle],
    colour: &dyn Fn(ColliderHandle, &Hit) -> [f64; 3],
    markers: &[Marker],
) -> Vec<u8> {
    let solid: Vec<_> = world
        .physics
        .colliders
        .iter()
        .filter(|(h, c)| observed.contains(h) || !c.is_sensor())
        .map(|(h, c)| (h, c, observed.contains(&h)))
        .collect();
    let origin = world.frame.inverse_transform_point(&Point3::from(camera.pose.translation.vector));
    let mut image = Vec::with_capacity((camera.width * camera.height * 3) as usize);
    for v in 0..camera.height {
        for u in 0..camera.width {
            let dir = camera.ray_direction(u, v);
            let local = world.frame.inverse_transform_vector(&dir);
            let ray = Ray::new(vec_to_glam(&origin.coords), vec_to_glam(&local));
            // (distance, colour, normal in the task frame)
            let mut best: Option<(f64, [f64; 3], Vector3<f64>)> = None;
            let mut consider = |t: f64, rgb: [f64; 3], n: Vector3<f64>| {
                if t > 0.0 && best.as_ref().is_none_or(|b| t < b.0) {
                    best = Some((t, rgb, n));
                }
            };
            for (h, c, seen) in &solid {
                if let Some(hit) = c.shape().cast_ray_and_get_normal(c.position(), &ray, camera.max_depth as f32, true)
                {
                    let t = hit.time_of_impact as f64;
                    let rgb = if *seen {
                        let point = Point3::from(camera.pose.translation.vector + dir * t);
                        colour(*h, &Hit { point, ray_dir: dir, feature: hit.feature, subshape: hit.subshape })
                    } else {
                        [0.62, 0.62, 0.64]
                    };
                    consider(t, rgb, vec_from_glam(hit.normal));
                }
            }
            for (centre, radius, rgb) in markers {
                let c = world.frame.inverse_transform_point(centre) - origin;
                let (b, q) = (c.dot(&local), c.norm_squared() - radius * radius);
                if b * b >= q {
                    let t = b - (b * b - q).sqrt();
                    consider(t, *rgb, (local * t - c).normalize());
                }
            }
            if local.z < -1e-9 {
                let t = (FLOOR_BELOW_TABLE - origin.z) / local.z;
                let p = origin + local * t;
                let checker = ((p.x / 0.05).floor() + (p.y / 0.05).floor()).rem_euclid(2.0) == 0.0;
                consider(t, if checker { [0.86, 0.85, 0.82] } else { [0.78, 0.77, 0.74] }, Vector3::z());
            }
            let rgb = match best {
                Some((_, rgb, n)) => {
                    let light = 0.35 + 0.65 * n.normalize().dot(&-local).abs();
                    rgb.map(|x| x * light)
                }
                None => [0.93, 0.94, 0.96],
            };
            image.extend(rgb.map(|x| (x.clamp(0.0, 1.0) * 255.0).round() as u8));
        }
    }
    image
}

/// The pixel rectangle `[u0, u1) × [v0, v1)` covering the projections of the
/// colliders' bounding boxes (in task coordinates, mapped to the world by
/// `frame`); the whole image when a corner lies behind the camera.
fn pixel_window(
    cam: &Camera,
    frame: &Pose,
    colliders: &[(ColliderHandle, &rapier3d::prelude::Collider)],
) -> Option<(u32, u32, u32, u32)> {
    let (mut lo, mut hi) = ((f64::MAX, f64::MAX), (f64::MIN, f64::MIN));
    for (_, c) in colliders {
        let aabb = c.compute_aabb();
        let (a, b) = (vec_from_glam(aabb.mins), vec_from_glam(aabb.maxs));
        for k in 0..8 {
            let corner = Point3::new(
                if k & 1 == 0 { a.x } else { b.x },
                if k & 2 == 0 { a.y } else { b.y },
                if k & 4 == 0 { a.z } else { b.z },
            );
            match cam.project(&(frame * corner)) {
                Some((u, v)) => {
                    lo = (lo.0.min(u), lo.1.min(v));
                    hi = (hi.0.max(u), hi.1.max(v));
                }
                None => return Some((0, cam.width, 0, cam.height)),
            }
        }
    }
    let clamp = |x: f64, n: u32| x.clamp(0.0, n as f64) as u32;
    let (u0, u1) = (clamp(lo.0.floor(), cam.width), clamp(hi.0.ceil() + 1.0, cam.width));
    let (v0, v1) = (clamp(lo.1.floor(), cam.height), clamp(hi.1.ceil() + 1.0, cam.height));
    (u0 < u1 && v0 < v1).then_some((u0, u1, v0, v1))
}

/// Farthest point sampling to exactly `n` points, starting from the first point: each
/// next point is the first of those farthest from the points chosen so far.
/// Fewer than `n` points are repeated in order to fill the cloud; none gives `n`
/// zero points (the caller's observation then reports zero visible points).
///
/// The positions are read as three coordinate arrays and each pass over them runs in
/// lanes of [`LANES`] points, so that it vectorises; every distance is the same sum of
/// the same squares in the same order as [`fps_reference`]'s, so the choice is its bit
/// for bit (tested), and an episode's observations are what they were.
pub fn farthest_point_sampling(points: &[ColouredPoint], n: usize) -> Vec<ColouredPoint> {
    sample_with(points, n, fps_pass)
}

/// A cloud of `n` or fewer points, which needs no sampling: repeated in order to `n`
/// points, or `n` zero points from none; `None` when there are more.
fn filled(points: &[ColouredPoint], n: usize) -> Option<Vec<ColouredPoint>> {
    if points.is_empty() {
        return Some(vec![[0.0; 6]; n]);
    }
    (points.len() <= n).then(|| points.iter().cycle().take(n).copied().collect())
}

/// One pass of farthest point sampling: `(xs, ys, zs, nearest, centre)` → the next point.
type Pass = fn(&[f64], &[f64], &[f64], &mut [f64], usize) -> usize;

/// [`farthest_point_sampling`] with the passes of `pass`.
fn sample_with(points: &[ColouredPoint], n: usize, pass: Pass) -> Vec<ColouredPoint> {
    if let Some(filled) = filled(points, n) {
        return filled;
    }
    // Padded to whole lanes with copies of the first point: at distance 0 from a chosen
    // point, a copy is never the strictly farthest one while a real point is farther.
    let len = points.len().div_ceil(LANES) * LANES;
    let coordinate =
        |k: usize| -> Vec<f64> { (0..len).map(|i| points[if i < points.len() { i } else { 0 }][k]).collect() };
    let (xs, ys, zs) = (coordinate(0), coordinate(1), coordinate(2));
    let mut nearest = vec![f64::INFINITY; len];
    let mut chosen = Vec::with_capacity(n);
    let mut current = 0;
    for _ in 0..n {
        chosen.push(points[current]);
        current = pass(&xs, &ys, &zs, &mut nearest, current);
    }
    chosen
}

/// One pass of [`farthest_point_sampling`]: lowers each point's squared distance to
/// the chosen ones (`nearest`) by its distance to point `centre` and returns the first
/// point farthest from them. On x86-64 CPUs with AVX-512 eight lanes at a time, with
/// AVX2 four, else two (checked per call); the same numbers either way.
fn fps_pass(xs: &[f64], ys: &[f64], zs: &[f64], nearest: &mut [f64], centre: usize) -> usize {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx512f") {
        // SAFETY: the CPU has AVX-512F, the only feature the function is compiled for.
        return unsafe { fps_pass_avx512(xs, ys, zs, nearest, centre) };
    }
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2, the only feature the function is compiled for.
        return unsafe { fps_pass_avx2(xs, ys, zs, nearest, centre) };
    }
    fps_pass_lanes(xs, ys, zs, nearest, centre)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn fps_pass_avx512(xs: &[f64], ys: &[f64], zs: &[f64], nearest: &mut [f64], centre: usize) -> usize {
    fps_pass_lanes(xs, ys, zs, nearest, centre)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn fps_pass_avx2(xs: &[f64], ys: &[f64], zs: &[f64], nearest: &mut [f64], centre: usize) -> usize {
    fps_pass_lanes(xs, ys, zs, nearest, centre)
}

/// [`fps_pass`] in [`LANES`] lanes: each keeps its largest distance and the first point
/// at it, and of the lanes' the largest wins, the first point among equals (the plain
/// loop's strict `>` from the first point on).
#[inline(always)]
fn fps_pass_lanes(xs: &[f64], ys: &[f64], zs: &[f64], nearest: &mut [f64], centre: usize) -> usize {
    let (cx, cy, cz) = (xs[centre], ys[centre], zs[centre]);
    let mut far = [f64::NEG_INFINITY; LANES];
    let mut at = [0u64; LANES];
    for (chunk, (((near, x), y), z)) in nearest
        .chunks_exact_mut(LANES)
        .zip(xs.chunks_exact(LANES))
        .zip(ys.chunks_exact(LANES))
        .zip(zs.chunks_exact(LANES))
        .enumerate()
    {
        for k in 0..LANES {
            // `f64::min` of the two, NaN included (a NaN distance keeps `near`), in one compare.
            let d = (x[k] - cx).powi(2) + (y[k] - cy).powi(2) + (z[k] - cz).powi(2);
            let d = if d < near[k] { d } else { near[k] };
            near[k] = d;
            let farther = d > far[k];
            far[k] = if farther { d } else { far[k] };
            at[k] = if farther { (chunk * LANES + k) as u64 } else { at[k] };
        }
    }
    let mut best = 0;
    for k in 1..LANES {
        if far[k] > far[best] || (far[k] == far[best] && at[k] < at[best]) {
            best = k;
        }
    }
    at[best] as usize
}

/// Points per lane of [`farthest_point_sampling`]'s passes (AVX-512 holds 8 f64).
const LANES: usize = 8;

/// [`farthest_point_sampling`] as written plainly, one point at a time: the
/// definition its tests hold it to.
pub fn fps_reference(points: &[ColouredPoint], n: usize) -> Vec<ColouredPoint> {
    if let Some(filled) = filled(points, n) {
        return filled;
    }
    let dist2 =
        |a: &ColouredPoint, b: &ColouredPoint| (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2);
    let mut nearest = vec![f64::INFINITY; points.len()];
    let mut chosen = Vec::with_capacity(n);
    let mut current = 0;
    for _ in 0..n {
        chosen.push(points[current]);
        let c = points[current];
        let mut far = (0, -1.0);
        for (i, p) in points.iter().enumerate() {
            let d = dist2(p, &c).min(nearest[i]);
            nearest[i] = d;
            if d > far.1 {
                far = (i, d);
            }
        }
        current = far.0;
    }
    chosen
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::WorldConfig;
    use rand::SeedableRng;
    use rapier3d::prelude::ColliderBuilder;

    #[test]
    fn a_sphere_seen_from_four_sides_lies_on_its_surface() {
        let mut world = World::new(Pose::identity(), WorldConfig::default());
        let (_, ball) = world.add_fixed(&Pose::translation(0.05, 0.0, 0.1), ColliderBuilder::ball(0.05));
        let cams = tetrahedral_rig(Point3::new(0.0, 0.0, 0.1), 0.8, 300.0, 160, 120);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        let raw = capture(&world, &cams, &[ball], &|_, _| [1.0, 0.0, 0.0], 0.0, &mut rng);
        assert!(raw.len() > 500, "only {} hits", raw.len());
        for p in &raw {
            let r = ((p[0] - 0.05).powi(2) + p[1].powi(2) + (p[2] - 0.1).powi(2)).sqrt();
            assert!((r - 0.05).abs() < 1e-4, "point at radius {r}");
            assert_eq!(&p[3..], &[1.0, 0.0, 0.0]);
        }
        // Seen from all around: points on both sides of every axis through the centre.
        for k in 0..3 {
            let c = [0.05, 0.0, 0.1][k];
            assert!(raw.iter().any(|p| p[k] > c + 0.03) && raw.iter().any(|p| p[k] < c - 0.03));
        }
        let cloud = farthest_point_sampling(&raw, 256);
        assert_eq!(cloud.len(), 256);
        // FPS spreads points: the closest pair is far apart compared with the pixel pitch.
        let min_gap = (0..256)
            .flat_map(|i| (0..i).map(move |j| (i, j)))
            .map(|(i, j)| {
                let (a, b) = (&cloud[i], &cloud[j]);
                ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
            })
            .fold(f64::MAX, f64::min);
        assert!(min_gap > 0.004, "closest pair {min_gap}");
    }

    #[test]
    fn fps_chooses_the_reference_points_bit_for_bit() {
        use rand::Rng;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        // Sizes on and off the lanes, a cloud on a grid (many equal distances, so ties
        // decide) and one with repeated points.
        for &(len, n) in &[(9, 8), (1000, 256), (1003, 1024), (5001, 1024), (4096, 1024)] {
            let mut cloud: Vec<ColouredPoint> = (0..len)
                .map(|_| [rng.r#gen(), rng.r#gen(), rng.r#gen(), rng.r#gen(), rng.r#gen(), rng.r#gen()])
                .collect();
            assert_eq!(farthest_point_sampling(&cloud, n), fps_reference(&cloud, n), "{len} random points");
            for (i, p) in cloud.iter_mut().enumerate() {
                let (a, b) = ((i % 17) as f64 * 0.01, (i / 17 % 13) as f64 * 0.01);
                *p = [a, b, if i % 5 == 0 { 0.0 } else { 0.02 }, p[3], p[4], p[5]];
            }
            assert_eq!(farthest_point_sampling(&cloud, n), fps_reference(&cloud, n), "{len} points on a grid");
        }
        let same = vec![[0.5, 0.5, 0.5, 1.0, 0.0, 0.0]; 20];
        assert_eq!(farthest_point_sampling(&same, 10), fps_reference(&same, 10), "one point repeated");
        // Each width this CPU runs, not only the one `fps_pass` picks.
        let mut passes: Vec<(&str, Pass)> = vec![("baseline", fps_pass_lanes)];
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx2") {
                // SAFETY: the CPU has AVX2.
                passes.push(("avx2", |x, y, z, near, c| unsafe { fps_pass_avx2(x, y, z, near, c) }));
            }
            if std::arch::is_x86_feature_detected!("avx512f") {
                // SAFETY: the CPU has AVX-512F.
                passes.push(("avx512", |x, y, z, near, c| unsafe { fps_pass_avx512(x, y, z, near, c) }));
            }
        }
        let cloud: Vec<ColouredPoint> =
            (0..3001).map(|_| [rng.r#gen(), rng.r#gen(), rng.r#gen(), 0.0, 0.0, 0.0]).collect();
        for (name, pass) in passes {
            assert_eq!(sample_with(&cloud, 1024, pass), fps_reference(&cloud, 1024), "the {name} pass");
        }
    }

    #[test]
    fn fps_pads_and_handles_empty_clouds() {
        let pts = vec![[1.0, 0.0, 0.0, 0.0, 0.0, 0.0], [2.0, 0.0, 0.0, 0.0, 0.0, 0.0]];
        let out = farthest_point_sampling(&pts, 5);
        assert_eq!(out.iter().map(|p| p[0]).collect::<Vec<_>>(), [1.0, 2.0, 1.0, 2.0, 1.0]);
        assert_eq!(farthest_point_sampling(&[], 3), vec![[0.0; 6]; 3]);
    }
}

// Smart Flash lens ring: 8 power-LED seats at 45 degrees on a ring that screws into the lens's
// filter thread.
//
// Print in MATTE BLACK PETG (PLA softens near 60 C; the LED stars run warm, see
// hardware/wiring.md "Heat"): white plastic glows when the LEDs fire and its glow moved the
// calibration spots. Print front face down (the flat side on the bed, thread up), 0.1-0.15 mm
// layers for the thread, 4 perimeters, no supports.
//
// LEDs: 3 W white power LEDs on 20 mm star boards (LZ1-10NW05, hardware/bom.csv), each under
// a 20 mm 60 degree optic in its holder. A star drops into its pocket from the front and is
// glued to the pocket floor with thermal adhesive; its two wires leave through the floor into
// the cable channel on the back face. Each seat leans toward the optical axis so the LED aims
// at the working distance (`aim_distance`), as the software's nominal LED axes assume.
// LED 0 sits at 12 o'clock; the index goes clockwise as seen from the subject (looking into
// the lens), as in the Smart Flash config. A notch in the rim marks LED 0.
//
// Cross-polarised kit (`polariser = true`; hardware/cross-polarised.md): a round
// recess `film_size` across over each LED takes a disc of linear polariser film, and a round
// recess in the front of the bore takes the lens-side polariser (a disc of the same film, or
// a thin glass polariser). Every recess has a key flat on its 12 o'clock side, horizontal
// whatever the LED's angle, so a disc cannot turn: cut the LED discs with the film's axis
// along the flat and the lens disc with its axis across the flat, and the pair is crossed.
// A raised tick at 3 o'clock marks the LED film axis (horizontal).
//
// Render: openscad -o lens_ring.stl -D filter_thread_d=58 lens_ring.scad

/* [Lens] */
// Filter-thread diameter of the lens in mm (52, 55, 58, 62, 67, 72, 77, 82 ...).
filter_thread_d = 58;
// Thread pitch in mm: 0.75 for nearly all filter threads (1.0 on some 86+ mm).
thread_pitch = 0.75;
// Length of the thread that screws into the lens, mm.
thread_length = 3.0;
// Radial clearance so the printed thread runs freely, mm.
thread_clearance = 0.15;
// Turn the thread start (degrees) if LED 0 does not end up at 12 o'clock on your lens.
thread_start_deg = 0;

/* [LEDs] */
// Radius of the LED circle in mm: set rig.ring_radius_mm in the config to the same value.
led_circle_r = 45;
led_count = 8;
// Star board (MCPCB) diameter and thickness, and the pocket's clearance around it.
star_d = 20.0;
star_t = 1.6;
star_clearance = 0.2;
// Height of the optic in its holder above the star, and how far it may stand proud of the
// front face.
optic_h = 11.0;
optic_proud = 4.0;
// Distance from the ring to the point on the axis the LEDs aim at (working distance minus
// rig.ring_offset_mm); 0 points every LED straight ahead.
aim_distance = 255;
// Wire holes through the pocket floor, at the star's two solder pads.
wire_hole_d = 2.5;
wire_pitch = 15.0;

/* [Cross-polarised kit] */
// Recesses for polariser film over the LEDs and across the bore.
polariser = false;
// Diameter of each LED film disc's recess, mm (cut the disc 0.3 mm smaller).
film_size = 22;
// Depth of the film recesses (film 0.2-0.3 mm thick plus a drop of glue or tape).
film_recess = 0.5;
// Diameter of the lens-side polariser disc and its recess depth, and the key flat's depth.
analyser_d = 0;        // 0: the bore plus 4 mm
analyser_recess = 1.2;
key_flat = 2.0;

/* [Ring] */
// Material behind each star (the pocket floor).
floor_t = 3.0;
// Radial width of material outside the pockets, mm.
rim_margin = 3.0;
// Cable channel on the back face along the LED circle, and its exit at the top.
channel_w = 4.0;
channel_depth = 2.5;
exit_angle = 22.5;

$fn = 120;

thread_d = filter_thread_d - 2 * thread_clearance;
thread_depth = 0.6 * thread_pitch;          // ISO external thread: 0.613 P
bore_d = filter_thread_d - 2 * (thread_depth + 1.2);
pocket_d = star_d + 2 * star_clearance;
seat_depth = star_t + optic_h - optic_proud;  // front face to the pocket floor
plate_t = seat_depth + floor_t;
analyser = analyser_d > 0 ? analyser_d : bore_d + 4;
// with the kit the square windows' corners need room too
outer_r = led_circle_r + max(pocket_d / 2, polariser ? film_size / 2 : 0) + rim_margin;
tilt = aim_distance > 0 ? atan(led_circle_r / aim_distance) : 0;

assert(led_circle_r - pocket_d / 2 - 1 > filter_thread_d / 2 + 1,
       "led_circle_r too small for this filter thread: the LEDs would cut into the thread");
assert(2 * led_circle_r * sin(180 / led_count) > pocket_d + 2,
       "led_circle_r too small for this many stars: neighbouring pockets would merge");
assert(!polariser || film_size > pocket_d + 1,
       "film_size must be larger than the LED pocket");
assert(!polariser || 2 * led_circle_r * sin(180 / led_count) > film_size + 1,
       "film_size too large for this many LEDs: neighbouring windows would merge");
assert(!polariser || analyser < 2 * (led_circle_r - film_size / 2) - 2,
       "analyser_d too large: its recess would reach the LED windows");
assert(floor_t - pocket_d / 2 * sin(tilt) > 0.8,
       "floor_t too thin for this tilt: the pocket would break through the back face");

// Position of LED i: 12 o'clock is +y; seen from the subject (from -z, the front) clockwise
// runs towards -x.
function led_xy(i) = led_circle_r * [-sin(i * 360 / led_count), cos(i * 360 / led_count)];

// Single-start right-hand thread: a cross-section whose radius rises and falls once per turn,
// twisted one turn per pitch, has a triangular axial profile (left-hand rule of
// linear_extrude, hence the negative twist).
module thread(d, pitch, length, depth) {
    steps = max(12, $fn);
    profile = [for (k = [0 : steps - 1])
        let (a = 360 * k / steps, t = 1 - abs(2 * k / steps - 1))
        (d / 2 - depth + depth * t) * [cos(a), sin(a)]];
    linear_extrude(height = length, twist = -360 * length / pitch,
                   slices = ceil(length / pitch * steps / 4), convexity = 4)
        difference() {
            polygon(profile);
            circle(d = bore_d);
        }
}

// Seat of LED i in its own frame: x radially outward, y along the ring, origin at the centre
// of the pocket floor; the pocket opens toward the front face (-z), leaning inward by `tilt`.
module seat() {
    rotate([0, tilt, 0]) {
        translate([0, 0, -seat_depth - 2]) cylinder(d = pocket_d, h = seat_depth + 2);
        for (side = [-1, 1]) translate([0, side * wire_pitch / 2, -1])
            cylinder(d = wire_hole_d, h = floor_t + 3);
    }
}

module ring() {
    difference() {
        cylinder(r = outer_r, h = plate_t);
        translate([0, 0, -1]) cylinder(d = bore_d, h = plate_t + 2);
        for (i = [0 : led_count - 1])
            translate([each led_xy(i), seat_depth]) rotate(90 + i * 360 / led_count) seat();
        // cable channel: a groove on the back face joining the seats ...
        translate([0, 0, plate_t - channel_depth])
            difference() {
                cylinder(r = led_circle_r + channel_w / 2, h = channel_depth + 1);
                translate([0, 0, -1]) cylinder(r = led_circle_r - channel_w / 2, h = channel_depth + 3);
            }
        // ... and leaving radially at the top, towards the hot-shoe box
        rotate(exit_angle) translate([-channel_w / 2, led_circle_r, plate_t - channel_depth])
            cube([channel_w, outer_r, channel_depth + 1]);
        // notch marking LED 0 (12 o'clock) on the front edge
        translate([0, outer_r, 0]) rotate(45) cube([2.5, 2.5, plate_t * 3], center = true);
        if (polariser) film_recesses();
    }
    if (polariser) film_axis_tick();
}

// A disc recess of diameter d with a horizontal key flat on its +y side.
module keyed_disc(d) {
    difference() {
        circle(d = d);
        translate([-d, d / 2 - key_flat]) square([2 * d, d]);
    }
}

// The LED film recesses and the lens-side polariser's recess in front of the bore.
module film_recesses() {
    for (i = [0 : led_count - 1])
        translate([each led_xy(i), -1]) linear_extrude(film_recess + 1) keyed_disc(film_size);
    translate([0, 0, -1]) linear_extrude(analyser_recess + 1) keyed_disc(analyser);
}

// A tick on the rim at 3 o'clock along the LED film axis (horizontal).
module film_axis_tick() {
    translate([outer_r - 0.5, -1, 0]) cube([2.5, 2, plate_t]);
}

ring();
translate([0, 0, plate_t - 0.01])
    rotate(thread_start_deg) thread(thread_d, thread_pitch, thread_length + 0.01, thread_depth);

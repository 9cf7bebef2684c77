// Smart Flash hot-shoe box, base: foot for the camera's hot shoe, battery bay, ledges for the
// deck, openings for the Pi's ports, the LED cable and the UPS board's charging input.
// Print upright (foot down) in matte black, 0.2 mm layers, supports only under the foot's
// overhang. Dimensions: lib/hotshoe_box.scad.
//
// Render: openscad -o hotshoe_base.stl hotshoe_base.scad

include <lib/hotshoe_box.scad>

$fn = 48;

module openings() {
    // rear end (-x): the Pi's USB and Ethernet ports: camera cable and USB stick
    translate([-outer.x / 2 - 1, -inner.y / 2 + 2, deck_z + deck_t + standoff_h])
        cube([wall + 2, inner.y - 4, pi_stack_h - 8]);
    // side (-y): USB-C power and micro-HDMI of the Pi
    translate([-inner.x / 2 + 4, -outer.y / 2 - 1, deck_z + deck_t + standoff_h - 1])
        cube([44, wall + 2, 10]);
    // front end (+x): LED cable to the lens ring, and the UPS board's charging input
    translate([outer.x / 2 - wall - 1, 0, deck_z + deck_t + standoff_h + 12])
        rotate([0, 90, 0]) cylinder(d = 8, h = wall + 2);
    translate([outer.x / 2 - wall - 1, -12, floor_t + 3])
        cube([wall + 2, 24, battery.z - 6]);
}

module base() {
    difference() {
        union() {
            difference() {
                rounded_block(outer, corner_r);
                translate([0, 0, floor_t]) rounded_block([inner.x, inner.y, inner.z + 1], corner_r - wall / 2);
                openings();
            }
            // ledges carrying the deck along both long walls
            for (side = [-1, 1])
                translate([-inner.x / 2, side > 0 ? inner.y / 2 - 3 : -inner.y / 2, deck_z - 3])
                    cube([inner.x, 3, 3]);
            // hot-shoe foot below the floor
            translate([-shoe_neck.x / 2, -shoe_neck.y / 2, -shoe_neck.z]) cube(shoe_neck);
            translate([-shoe_foot.x / 2, -shoe_foot.y / 2, -shoe_neck.z - shoe_foot.z]) cube(shoe_foot);
        }
        xsync_bore();
    }
}

// The X-sync spring pin's bore through the foot, neck and floor at the shoe's centre, so its
// its tip stands proud of the foot (pin length xsync_pin_len) and its wire comes up inside the box.
module xsync_bore() {
    if (xsync_pin) {
        z0 = -shoe_neck.z - shoe_foot.z - 0.01;
        translate([0, 0, z0]) cylinder(d = xsync_pin_d, h = shoe_neck.z + shoe_foot.z + floor_t + 0.02);
    }
}

base();

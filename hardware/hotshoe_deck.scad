// Smart Flash hot-shoe box, deck: the plate on the base's ledges above the UPS board,
// carrying the Raspberry Pi 4 or 5 on four M2.5 standoffs (self-tapping holes), with a slot
// for the UPS board's 5 V and I2C wires. Print flat in matte black. Dimensions:
// lib/hotshoe_box.scad.
//
// Render: openscad -o hotshoe_deck.stl hotshoe_deck.scad

include <lib/hotshoe_box.scad>

$fn = 32;

module deck() {
    size = [inner.x - 0.6, inner.y - 0.6, deck_t];
    difference() {
        rounded_block(size, corner_r - wall / 2);
        // the UPS board's 5 V, GND and I2C wires up to the header
        translate([-size.x / 2 + 6, -size.y / 2 + 4, -1]) cube([30, 8, deck_t + 2]);
    }
    for (dx = [0, pi_holes.x], dy = [0, pi_holes.y])
        translate([-pi_size.x / 2 + pi_hole_inset + dx, -pi_size.y / 2 + pi_hole_inset + dy,
                   deck_t - 0.01])
            difference() {
                cylinder(d = 6, h = standoff_h);
                cylinder(d = 2.2, h = standoff_h + 1);   // M2.5 self-tapping
            }
}

deck();

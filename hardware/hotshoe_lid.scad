// Smart Flash hot-shoe box, lid: OLED window, holes for the shutter and mode buttons, pegs
// for the OLED module, and a lip that holds it in the base. Print top face down in matte
// black. Dimensions: lib/hotshoe_box.scad.
//
// Render: openscad -o hotshoe_lid.stl hotshoe_lid.scad

include <lib/hotshoe_box.scad>

$fn = 48;
lip_h = 4;
fit = 0.3;      // gap between lip and base wall

module lid() {
    difference() {
        union() {
            rounded_block([outer.x, outer.y, lid_t], corner_r);
            // lip inside the base's walls
            translate([0, 0, lid_t - 0.01]) difference() {
                rounded_block([inner.x - 2 * fit, inner.y - 2 * fit, lip_h], corner_r - wall / 2);
                translate([0, 0, -1])
                    rounded_block([inner.x - 2 * fit - 4, inner.y - 2 * fit - 4, lip_h + 2],
                                  corner_r - wall / 2 - 2);
            }
        }
        translate([oled_center.x, oled_center.y, -1])
            translate([-oled_window.x / 2, -oled_window.y / 2, 0])
                cube([oled_window.x, oled_window.y, lid_t + 2]);
        for (c = button_centers) translate([c.x, c.y, -1]) cylinder(d = button_d, h = lid_t + 2);
    }
    // pegs for the OLED module's holes (the module hangs under the window)
    for (dx = [-1, 1], dy = [-1, 1])
        translate([oled_center.x + dx * oled_holes.x / 2, oled_center.y + dy * oled_holes.y / 2,
                   lid_t - 0.01])
            cylinder(d = 1.8, h = 3);
}

lid();

// Shared dimensions of the Smart Flash hot-shoe box (base, deck, lid), in mm.
// Included by hotshoe_base.scad, hotshoe_deck.scad and hotshoe_lid.scad: change a value here
// and all three parts follow.
//
// Stack, bottom to top: hot-shoe foot, floor, battery (the UPS board and its cells), deck on two
// ledges, Raspberry Pi 4 or 5 on standoffs with the LED driver board on its 40-pin header,
// lid with OLED window and two buttons. The long axis runs along the lens (x forward).

// Raspberry Pi 4 / 5: same board outline and M2.5 hole pattern (58 x 49, 3.5 from the edges).
pi_size = [85, 56];
pi_holes = [58, 49];
pi_hole_inset = 3.5;
// Pi on standoffs plus the driver board (HAT-size protoboard) on the header: tallest point.
pi_stack_h = 30;
standoff_h = 5;

// The UPS board with its two 18650 cells, lying flat on the floor: length, width, height
// (Waveshare UPS HAT (B): 85 x 56 mm board, cells in holders on it; measure yours).
battery = [90, 60, 26];

wall = 2.4;
floor_t = 2.4;
deck_t = 2.0;
lid_t = 2.4;
clearance = 1.0;
corner_r = 4;

inner = [max(pi_size.x, battery.x) + 2 * clearance,
         max(pi_size.y, battery.y) + 2 * clearance,
         battery.z + 1 + deck_t + standoff_h + pi_stack_h];
outer = [inner.x + 2 * wall, inner.y + 2 * wall, floor_t + inner.z];
deck_z = floor_t + battery.z + 1;        // underside of the deck, on the ledges

// ISO 518 hot-shoe foot: 18 mm wide plate sliding under the shoe's rails, on a neck.
shoe_foot = [18, 18.0, 2.0];
shoe_neck = [16, 11.5, 3.5];
// X-sync: a spring (pogo) pin through the centre of the foot touches the shoe's centre
// contact (hardware/wiring.md, "X-sync input"): barrel hole diameter and pin length; set
// xsync_pin = false for a box without burst capture.
xsync_pin = true;
xsync_pin_d = 2.6;
xsync_pin_len = 10;

// 0.96" 128x64 OLED module: visible window and the module's mounting holes.
oled_window = [24, 13];
oled_holes = [23.5, 23.8];
oled_center = [-inner.x / 2 + 24, 0];
// Buttons (12 mm tactile switches with caps): shutter and mode.
button_d = 12.4;
button_centers = [[inner.x / 2 - 16, -inner.y / 4], [inner.x / 2 - 16, inner.y / 4]];

module rounded_block(size, r) {
    linear_extrude(height = size.z)
        offset(r = r) square([size.x - 2 * r, size.y - 2 * r], center = true);
}

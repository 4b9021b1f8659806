# Single-object drops for the CI training tests: three convex categories (no VHACD decompositions),
# four materials of very different damping, 1 s clips, coarse tets and few modes.
name: ci_single
description: one object per clip (ball, block, cylinder; convex hulls, no decompositions) dropped on the ground or a table
n_clips: 400
scenarios: [flat_ground_drop_one, table_drop_one]
materials: [steel, wood, polycarbonate, ceramic]
categories: [ball, block, cylinder]
duration_s: 1.0
transfer: none
video: false
video_resolution: [64, 64]
appearance: textureless
tet_resolution: 0.1
mode_budget: 40

# One sounding object per clip, every single-object scenario, the seven Sound-20K materials, 2 s clips:
# the closest synthetic counterpart of a real one-shot recording of a struck object.
name: single_object
description: 1,000 audio-only clips with one object each, all single-object scenarios
n_clips: 1000
scenarios: [corner_throw_one, dining_floor_one, flat_ground_drop_one, ramp_roll_one, shell_roll_one,
            staircase_tumble_one, study_floor_one, study_shelf_one, table_drop_one, uneven_drop_one]
duration_s: 2.0
transfer: none
video: false

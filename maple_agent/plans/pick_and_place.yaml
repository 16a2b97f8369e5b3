# Pick one object and put it on top of another, both named by referring expressions.
# The destination is segmented in the first observation, before the arm is in the way.
#   maple-agent run plans/pick_and_place.yaml --seed 3
name: pick_and_place
description: Pick the object the query names and place it on the object the destination names.
scene: {split: seen, seed: 3, n_objects: 4}
vars:
  query: I need the black tin.
  destination: Hand me the purple rectangular object.
steps:
  - tool: observe
    save_as: obs
  - tool: segment_target
    args: {query: "${vars.destination}", observation_id: "${obs.observation_id}"}
    save_as: destination
  - tool: ensemble_masks
    args: {query: "${vars.query}", observation_id: "${obs.observation_id}"}
    save_as: detect
    fallback:
      - tool: zero_shot_grasp
        args: {query: "${vars.query}", observation_id: "${obs.observation_id}"}
  - do:
      - tool: execute_grasp
        args: {grasp_id: "${detect.grasps[0].grasp_id}"}
      - tool: lift
        args: {height_m: 0.2}
      - tool: verify_grasp
        args: {grasp_id: "${detect.grasps[0].grasp_id}"}
    retry: {max_attempts: 3}
  - tool: place
    args: {mask_id: "${destination.mask_id}", clearance_m: 0.015}
  - tool: move_home

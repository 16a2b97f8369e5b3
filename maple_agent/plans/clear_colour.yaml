# Clear the table of every object of one colour: look, find one, pick it, drop it in a
# zone beside the table's camera view, and again, until perception finds none.
# The loop is data: one iteration per free drop zone; it ends early when detection
# finds nothing (not_found / no_grasp) or its mask confidence falls below min_confidence.
#   maple-agent run plans/clear_colour.yaml --seed 5 --var query="the red object"
name: clear_colour
description: Move every object of a colour off the workspace into drop zones outside the camera's view.
scene: {split: seen, seed: 5, n_objects: 4}
vars:
  query: Pick up the red object.
  min_confidence: 0.5
  drop_zones:   # surface points left of the workspace, outside the overhead camera's view
    - [0.36, 0.43, 0.0]
    - [0.48, 0.43, 0.0]
    - [0.60, 0.43, 0.0]
steps:
  - for_each: ${vars.drop_zones}
    stop_on: [not_found, no_grasp]
    steps:
      - tool: observe
        save_as: obs
      - tool: detect_grasp
        args: {query: "${vars.query}", observation_id: "${obs.observation_id}"}
        save_as: target
      - stop_if: {value: "${target.confidence}", lt: "${vars.min_confidence}"}
        note: nothing of that colour is left
      - do:
          - tool: execute_grasp
            args: {grasp_id: "${target.grasps[0].grasp_id}"}
          - tool: lift
            args: {height_m: 0.15}
          - tool: verify_grasp
            args: {grasp_id: "${target.grasps[0].grasp_id}"}
        retry: {max_attempts: 3, ladder: [next_grasp, reobserve]}
      - tool: place
        args: {position: "${loop.item}"}
      - tool: move_home

# Pick the object a referring expression names, lift it and check the hold.
# Detection is MapleGrasp with mask ensembling (the second source's mask is pooled when the
# network is unsure, or the query has words it never learnt); when that gives no usable
# grasp, the zero-shot grasp. The closed loop: a failed grasp (the jaw shut on nothing,
# the object slipped, the target still standing where it was, or what was taken not what
# the query names: wrong_object, put back where it stood first) is retried with the
# next-ranked grasp, then a fresh observation, then ensembling forced. The run succeeds
# only when verify_grasp finds the hold and the object matching the query.
#   maple-agent run plans/pick_and_lift.yaml --seed 10
#   maple-agent run plans/pick_and_lift.yaml --seed 4 --var query="Get the orange carton."
name: pick_and_lift
description: Find the object the query names, grasp it, lift it and verify the hold; retry by the ladder.
scene: {split: seen, seed: 10, n_objects: 4}
vars:
  query: Pick up the orange can.
  lift_height: 0.2
steps:
  - tool: observe
    save_as: obs
  - tool: ensemble_masks
    args:
      query: ${vars.query}
      observation_id: ${obs.observation_id}
      k: 8
    save_as: detect
    fallback:  # no usable grasp on the chosen mask: the zero-shot grasp, no network at all
      - tool: zero_shot_grasp
        args: {query: "${vars.query}", observation_id: "${obs.observation_id}"}
  - note: grasp, lift and check; each attempt is its own logged set of steps
    do:
      - tool: execute_grasp
        args: {grasp_id: "${detect.grasps[0].grasp_id}"}
      - tool: lift
        args: {height_m: "${vars.lift_height}"}
      - tool: verify_grasp
        args: {grasp_id: "${detect.grasps[0].grasp_id}"}
    retry:
      max_attempts: 4
      ladder: [next_grasp, reobserve, ensemble]

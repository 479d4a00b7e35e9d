"""POLISH's algorithm, in plain Python, numpy and torch: nothing here imports Ray (a test checks).

envs/       exact MuJoCo snapshot/restore and a batched step path (the search's model)
search/     the MCTS expert
segments    start states and one segment's search (Algorithm 1, lines 6-14)
rollout     rolling out the policy and running its episodes (line 3, evaluation)
learning/   targets, losses, the gradient update, the learner (line 15)
policy      SB3's ActorCriticPolicy with frozen normalisation; numpy_policy: its numpy twin
reference   Algorithm 1 in one process: the oracle the distributed run must equal
"""

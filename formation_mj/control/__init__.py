"""The control side: the papers' controllers (`controllers`), the formation and its virtual
leader (`formation`), reference trajectories (`trajectories`), leader motions of the
leader-follower controllers (`leaders`), feasibility reports (`feasibility`) and what a
controller can know of the robots (`sensing`: odometry, message channel, range readings;
`camera`: seed 004's field-of-view camera, through the simulator's line-of-sight and
nearest-obstacle queries).

Nothing here imports a simulator backend: controllers see `controllers.base.Observation`.
"""

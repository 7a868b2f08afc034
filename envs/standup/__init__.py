"""The humanoid stand-up task of thesis chapter 3, on our own DarwIn-OP-like body (headless).

``body`` holds the robot (one spec table, a URDF generated from it, the pybullet wrapper);
``poses`` the key poses and the manual motions M_F / M_B; ``reward`` the five-term reward of
section 3.3; ``env`` the gymnasium envs ``adfq/StandupPose-v0`` and ``adfq/Standup-v0``.
"""

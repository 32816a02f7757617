"""Learned contact point selection (paper §3.2, §4): dataset, robot features, UniContactNet.

Modules: objects (procedural training objects), grasps (hierarchical grasp sampling),
dataset (sharded .npz examples), pointnet2 (FPS / ball query / set abstraction in torch),
robot_features (point-cloud autoencoder over the 2n+1 feature configurations),
model (UniContactNet), train, evaluate, ablation, initializer (NetworkInitializer).
Heavy imports (torch) live in the modules that need them; see docs/learning.md.
"""

"""MapleGrasp: mask-guided feature pooling for language-driven grasping."""

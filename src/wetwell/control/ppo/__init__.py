"""PPO with a Beta policy and truncated GAE (DIGEST §6, Appendix B)."""

# rl-starter-files' PPO settings (lcswillems/rl-starter-files, scripts/train.py defaults for
# --algo ppo) in our names: 16 envs x 128 steps, 4 epochs of 256, Adam lr 1e-3 (constant),
# gamma 0.99, GAE 0.95, clip 0.2, entropy 0.01, value 0.5, grad norm 0.5. Like its ACModel
# the image goes through one conv trunk shared by actor and critic. MiniGrid's Dict
# observation is reduced to its 7x7x3 image (the text `mission` is constant per env id).
# Evaluation samples actions from the policy, as rl-starter-files' evaluate.py does (its
# --argmax is off by default): the greedy policy loops on a few no-op states where the
# policy it learnt walks on (docs/atari.md, MiniGrid). `rlplaybook eval RUN --greedy`
# still reads the greedy figure.
eval_deterministic: false
env_wrappers: ["minigrid.wrappers:ImgObsWrapper"]
total_steps: 300000
n_envs: 16
n_steps: 128
n_epochs: 4
batch_size: 256
lr: 1.0e-3
lr_schedule: constant
gamma: 0.99
gae_lambda: 0.95
clip_eps: 0.2
ent_coef: 0.01
vf_coef: 0.5
max_grad_norm: 0.5
shared_network: true
eval_every: 50000
eval_episodes: 20

# The paper's policy curriculum (section 3.4) on Qwen2.5-7B-Instruct: stage 1 the three TextUI kinds
# in the paper's order (dense captions, element functionality, state transitions), stage 2
# behaviour cloning on valuable and rollback trajectories. Stage 2 continues stage 1's adapter.
# Paths are relative to this file: copy it into the folder where `websynth dataset` wrote data/.
#   websynth dataset textui transitions.jsonl -o data/textui --images --max-tokens 8192 --tokenizer /models/Qwen2.5-7B-Instruct
#   websynth dataset trajectories sft.jsonl -o data/trajectories --max-tokens 8192 --tokenizer /models/Qwen2.5-7B-Instruct
#   websynth train policy.yaml            (one GPU)
#   accelerate launch --num_processes 4 -m cli.main train policy.yaml   (four GPUs, same code)
base_model: /models/Qwen2.5-7B-Instruct
output_dir: runs/policy
seed: 0
max_length: 8192
lora:
  r: 64                      # vLLM: --max-lora-rank 64 (or higher)
  alpha: 128
  dropout: 0.05
  target_modules: [q_proj, k_proj, v_proj, o_proj, gate_proj, up_proj, down_proj]
optim:
  learning_rate: 1.0e-4
  batch_size: 1
  gradient_accumulation_steps: 16
  epochs: 2
  warmup_steps: 20
  lr_scheduler: cosine
  gradient_checkpointing: true
  precision: auto            # bf16 on a GPU that has it
save_steps: 100
eval_steps: 100
logging_steps: 10
stages:
  - name: textui
    order: sequential        # the curriculum inside the stage: simpler kinds first
    eval_fraction: 0.05
    datasets:
      - {path: data/textui/dense_caption.jsonl}
      - {path: data/textui/element_functionality.jsonl}
      - {path: data/textui/state_transition.jsonl}
  - name: trajectories
    order: shuffled
    eval_fraction: 0.05
    datasets:
      - {path: data/trajectories/valuable.jsonl}
      - {path: data/trajectories/rollback.jsonl}

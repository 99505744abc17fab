# pre-commit hooks rlfj offers to other repositories (https://pre-commit.com/#new-hooks):
#   - repo: https://github.com/rlfj/rlfj
#     rev: v0.1.0
#     hooks:
#       - id: rlfj-validate
#         files: ^scenarios/.*\.ya?ml$
- id: rlfj-validate
  name: rlfj validate (scenario files)
  description: Check rlfj scenario files alone (schema, references, sweep values), without building the robot.
  entry: rlfj validate --schema-only
  language: python
  types: [yaml]
  files: \.ya?ml$
  require_serial: false

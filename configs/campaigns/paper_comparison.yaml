# The paper-fidelity rows of docs/results.md's SIL table: NFFC+PD with the printed and the
# variant learning law, and PD alone, on the paper's three roads.
name: paper-comparison
kind: sil
base: ../paper_sim.yaml
runs:
  - {label: NFFC+PD printed law, controller.mode: nffc+pd}
  - {label: NFFC+PD variant law, controller.mode: nffc+pd, controller.nffc.learning.law: variant}
  - {label: PD alone, controller.mode: pd}

/* tests/c/replay_vectors.c on qemu-system-arm -M mps2-an386 (Cortex-M4): everything in the
 * 4 MiB at 0 (ZBT SRAM: qemu loads the image there, nothing is copied), the stack at the
 * top of the 4 MiB at 0x20000000; newlib's rdimon crt0 zeroes .bss and asks the host (by
 * semihosting) for the command line. */
MEMORY
{
  CODE (rwx) : ORIGIN = 0x00000000, LENGTH = 4M
  DATA (rw)  : ORIGIN = 0x20000000, LENGTH = 4M
}
ENTRY(Reset_Handler)
__stack = ORIGIN(DATA) + LENGTH(DATA);
SECTIONS
{
  .vectors : { KEEP(*(.vectors)) } > CODE
  .text : { *(.text*) KEEP(*(.init)) KEEP(*(.fini)) *(.rodata*) } > CODE
  .ARM.exidx : { *(.ARM.exidx*) } > CODE
  .init_array : { __init_array_start = .; KEEP(*(.init_array*)) __init_array_end = .; } > CODE
  .fini_array : { __fini_array_start = .; KEEP(*(.fini_array*)) __fini_array_end = .; } > CODE
  .data : { *(.data*) } > CODE
  .bss : { __bss_start__ = .; *(.bss*) *(COMMON) __bss_end__ = .; } > CODE
  end = .;
  __end__ = .;
}

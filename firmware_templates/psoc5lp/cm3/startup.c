/*
 * startup.c - minimal Cortex-M3 start-up for the size report and the emulated measurement:
 * vector table (initial SP, reset), .data copy, .bss clear, main(). Not PSoC Creator's
 * Cm3Start.c (which also sets up clocks): only what the image needs to run.
 */
#include <stdint.h>

extern uint32_t _sidata, _sdata, _edata, _sbss, _ebss, _estack;
int main(void);
void Reset_Handler(void);
void Default_Handler(void);

__attribute__((section(".isr_vector"), used))
const uintptr_t sg_vectors[16] = {
    (uintptr_t)&_estack, (uintptr_t)Reset_Handler,
    (uintptr_t)Default_Handler, (uintptr_t)Default_Handler, (uintptr_t)Default_Handler,
    (uintptr_t)Default_Handler, (uintptr_t)Default_Handler, 0u, 0u, 0u, 0u,
    (uintptr_t)Default_Handler, (uintptr_t)Default_Handler, 0u,
    (uintptr_t)Default_Handler, (uintptr_t)Default_Handler
};

void Reset_Handler(void)
{
    const uint32_t *src = &_sidata;
    uint32_t *dst;
    for (dst = &_sdata; dst < &_edata; dst++) {
        *dst = *src++;
    }
    for (dst = &_sbss; dst < &_ebss; dst++) {
        *dst = 0u;
    }
    (void)main();
    for (;;) {
    }
}

void Default_Handler(void)
{
    for (;;) {
    }
}
